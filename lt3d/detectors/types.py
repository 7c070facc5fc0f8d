"""What flows between the detector parts: one LiDAR frame in, detections out (frozen dataclasses)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LidarFrame:
    """One sample's LiDAR input.

    Attributes:
        sample_token: the sample.
        points: (N,5) float32 x, y, z (m, sensor frame), intensity (0-255), time lag (s).
        sensor_to_output: (4,4) sensor -> the output table's frame (global for nuScenes, ego for AV2).
        boxes: (M,9) float32 GT boxes in the sensor frame (x, y, z, l, w, h, yaw, vx, vy), or None.
        labels: (M,) int64 GT class indices, or None.
    """

    sample_token: str
    points: np.ndarray
    sensor_to_output: np.ndarray
    boxes: np.ndarray | None = None
    labels: np.ndarray | None = None


@dataclass(frozen=True)
class Detections:
    """One sample's detections in the sensor frame.

    Attributes:
        boxes: (K,9) float32 x, y, z, l, w, h, yaw, vx, vy.
        scores: (K,) float32 in [0, 1].
        labels: (K,) int64 fine-class indices.
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray

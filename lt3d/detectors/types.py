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

    def gt(self) -> tuple[np.ndarray, np.ndarray]:
        """(boxes, labels) of a frame loaded with its GT (training); one without is a caller's bug."""
        if self.boxes is None or self.labels is None:
            raise ValueError(f"{self.sample_token}: the frame was loaded without its GT")
        return self.boxes, self.labels


@dataclass(frozen=True)
class Detections:
    """One sample's detections in the sensor frame.

    Attributes:
        boxes: (K,9) float32 x, y, z, l, w, h, yaw, vx, vy.
        scores: (K,) float32 in [0, 1].
        labels: (K,) int64 fine-class indices.
        attributes: (K,) int64 index into ``ATTRIBUTES`` (camera detectors), or None.
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    attributes: np.ndarray | None = None


@dataclass(frozen=True)
class CameraFrame:
    """One camera image of a sample, resized for a camera detector.

    Attributes:
        sample_token, camera: the image's sample and camera name.
        image: (H,W,3) uint8 RGB, resized to the detector's input size.
        intrinsic: (3,3) pinhole intrinsics of the resized image, pixels.
        cam_to_output: (4,4) camera (OpenCV axes: x right, y down, z forward) -> the output
            table's frame (global for nuScenes, ego for AV2).
        boxes: (M,9) float32 GT boxes in the camera frame: centre x, y, z (m), length, width,
            height (m), yaw (rad, the heading's angle in the camera's x-z plane: atan2(h_z, h_x)),
            vx, vz (m/s in the camera frame, NaN unknown); or None.
        labels: (M,) int64 GT fine-class indices, or None.
        boxes2d: (M,4) float32 image-clipped 2D boxes of the GT (x1, y1, x2, y2, resized pixels), or None.
        attributes: (M,) int64 attribute index into ``ATTRIBUTES`` (-1 none/unknown), or None.
    """

    sample_token: str
    camera: str
    image: np.ndarray
    intrinsic: np.ndarray
    cam_to_output: np.ndarray
    boxes: np.ndarray | None = None
    labels: np.ndarray | None = None
    boxes2d: np.ndarray | None = None
    attributes: np.ndarray | None = None

    def gt(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(boxes, labels, boxes2d) of an image loaded with its GT (training); one without is a
        caller's bug.
        """
        if self.boxes is None or self.labels is None or self.boxes2d is None:
            raise ValueError(f"{self.sample_token} {self.camera}: the image was loaded without its GT")
        return self.boxes, self.labels, self.boxes2d


@dataclass(frozen=True)
class Detections2D:
    """One image's 2D detections: ``boxes`` (K,4) float32 x1, y1, x2, y2 in the original image's
    pixels; ``scores`` (K,) float32; ``labels`` (K,) int64 fine-class indices.
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray


# nuScenes attribute names (the FCOS3D attribute head's classes, in this order).
ATTRIBUTES = (
    "cycle.with_rider",
    "cycle.without_rider",
    "pedestrian.moving",
    "pedestrian.standing",
    "pedestrian.sitting_lying_down",
    "vehicle.moving",
    "vehicle.parked",
    "vehicle.stopped",
)

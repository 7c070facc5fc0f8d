"""Global augmentation of a LiDAR frame: rotation about +z, scaling, flips (points and boxes together)."""

from __future__ import annotations

import numpy as np

from lt3d.detectors.config import AugmentConfig
from lt3d.geometry import wrap_angle


def augment_frame(
    points: np.ndarray, boxes: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Apply a random global flip, rotation and scale.

    Args:
        points: (N,5) x, y, z, intensity, lag.
        boxes: (M,9) x, y, z, l, w, h, yaw, vx, vy.
        cfg: the flip, rotation and scale ranges.
        rng: the generator the draws come from.

    Returns:
        New (points, boxes); the inputs are not modified.
    """
    points, boxes = points.copy(), boxes.copy()
    if cfg.flip:
        if rng.random() < 0.5:  # across the x axis: y -> -y
            points[:, 1] *= -1
            boxes[:, 1] *= -1
            boxes[:, 6] *= -1
            boxes[:, 8] *= -1
        if rng.random() < 0.5:  # across the y axis: x -> -x
            points[:, 0] *= -1
            boxes[:, 0] *= -1
            boxes[:, 6] = np.pi - boxes[:, 6]
            boxes[:, 7] *= -1
    angle = rng.uniform(-cfg.rotation_rad, cfg.rotation_rad)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]], dtype=np.float32)
    points[:, :2] = points[:, :2] @ rot.T
    boxes[:, :2] = boxes[:, :2] @ rot.T
    boxes[:, 7:9] = boxes[:, 7:9] @ rot.T
    boxes[:, 6] += angle
    scale = rng.uniform(*cfg.scale)
    points[:, :3] *= scale
    boxes[:, :6] *= scale
    boxes[:, 7:9] *= scale
    boxes[:, 6] = wrap_angle(boxes[:, 6])
    return points, boxes

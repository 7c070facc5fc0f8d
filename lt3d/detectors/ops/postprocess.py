"""Turning decoded candidates into a sample's detections (shared by every LiDAR head)."""

from __future__ import annotations

import numpy as np

from lt3d.bev_iou import nms_per_class
from lt3d.detectors.ops.pillars import PillarGrid
from lt3d.detectors.types import Detections


def finalize(
    boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, grid: PillarGrid, nms_iou: float, max_boxes: int
) -> Detections:
    """Keep candidates centred inside the grid, NMS within each class, at most ``max_boxes``.

    Args:
        boxes: (K,9) decoded boxes (sensor frame).
        scores: (K,) their scores.
        labels: (K,) their fine classes.
        grid: the pillar grid whose extent keeps a centre.
        nms_iou: the BEV IoU above which NMS suppresses.
        max_boxes: the most boxes kept.
    """
    x0, y0, _, x1, y1, _ = grid.range_m
    inside = (boxes[:, 0] >= x0) & (boxes[:, 0] < x1) & (boxes[:, 1] >= y0) & (boxes[:, 1] < y1)
    boxes, scores, labels = boxes[inside], scores[inside], labels[inside]
    kept = nms_per_class(boxes[:, [0, 1, 3, 4, 6]], scores, labels, nms_iou)[:max_boxes]
    return Detections(boxes[kept].astype(np.float32), scores[kept].astype(np.float32), labels[kept].astype(np.int64))

"""What every detector model provides to the training and detection engines.

A model is an ``nn.Module`` with:

* ``forward(*inputs) -> dict[str, Tensor]``: raw head outputs, where ``inputs`` is what its
  plug-in's ``model_inputs(batch)`` returns — ``(points, batch_index, batch_size)`` for LiDAR
  models, ``(images,)`` for camera models (``lt3d.detectors.plugin``);
* ``targets``: a picklable numpy callable run in the data-loader workers — LiDAR: ``(boxes (M,9),
  labels (M,)) -> dict[str, ndarray]``; camera: ``(CameraFrame) -> dict[str, ndarray]``
  (fixed-shape arrays are stacked per batch; keys starting with ``pos_`` are variable-length and
  concatenated with a ``pos_batch`` index);
* ``loss(outputs, targets, count_mean) -> dict[str, Tensor]`` with a ``loss`` total; ``count_mean``
  turns a local positive count into the mean over DDP ranks so that every rank normalises by the
  same number (identity in a single process);
* ``detect(outputs[, batch]) -> list[Detections]``: decoded boxes per sample or image scoring at
  least the config's ``score_threshold`` (the one place it is applied), NMS within each class only;
* LiDAR models: ``grid``, their ``PillarGrid`` (points outside it are dropped before batching).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch


def local_count(count: torch.Tensor) -> torch.Tensor:
    """The ``count_mean`` of a single process: a local count is already the mean over ranks."""
    return count


@dataclass(frozen=True)
class ClassStats:
    """Per-class box statistics of the training split, in the sensor frame.

    Attributes:
        mean_lwh: (C,3) mean length, width, height (m); classes absent from training get the
            mean over all boxes.
        mean_z: (C,) mean centre height (m).
        counts: (C,) number of training boxes.
    """

    mean_lwh: np.ndarray
    mean_z: np.ndarray
    counts: np.ndarray

    @classmethod
    def from_boxes(cls, boxes: np.ndarray, labels: np.ndarray, num_classes: int) -> ClassStats:
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 9)
        labels = np.asarray(labels, dtype=np.int64)
        counts = np.bincount(labels, minlength=num_classes)
        fallback_lwh = boxes[:, 3:6].mean(axis=0) if len(boxes) else np.array([1.0, 1.0, 1.0])
        fallback_z = float(boxes[:, 2].mean()) if len(boxes) else -1.0
        lwh = np.tile(fallback_lwh, (num_classes, 1))
        z = np.full(num_classes, fallback_z)
        for c in np.flatnonzero(counts):
            lwh[c] = boxes[labels == c, 3:6].mean(axis=0)
            z[c] = boxes[labels == c, 2].mean()
        return cls(lwh, z, counts)

    def to_dict(self) -> dict[str, Any]:
        return {"mean_lwh": self.mean_lwh.tolist(), "mean_z": self.mean_z.tolist(), "counts": self.counts.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ClassStats:
        return cls(np.asarray(data["mean_lwh"]), np.asarray(data["mean_z"]), np.asarray(data["counts"]))

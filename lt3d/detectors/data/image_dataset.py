"""The torch ``Dataset`` over a camera source, with horizontal-flip augmentation, and collation.

Items are deterministic in (seed, epoch, index), as for the LiDAR set. Images go to the model as
uint8 (3,H,W) tensors (normalised inside the model, so checkpoints carry their normalisation).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from lt3d.detectors.data.dataset import stack_fields
from lt3d.detectors.types import CameraFrame
from lt3d.geometry import wrap_angle


def flip_frame(frame: CameraFrame) -> CameraFrame:
    """Mirror an image left-right with its intrinsics and GT: x -> -x in the camera frame."""
    w = frame.image.shape[1]
    k = frame.intrinsic.copy()
    k[0, 2] = w - k[0, 2]
    gt_boxes, _, gt_2d = frame.gt()
    boxes = gt_boxes.copy()
    boxes[:, 0] *= -1
    boxes[:, 6] = wrap_angle(np.pi - boxes[:, 6])  # heading (h_x, h_z) -> (-h_x, h_z)
    boxes[:, 7] *= -1
    boxes2d = gt_2d.copy()
    boxes2d[:, [0, 2]] = w - gt_2d[:, [2, 0]]
    return replace(
        frame,
        image=np.ascontiguousarray(frame.image[:, ::-1]),
        intrinsic=k,
        boxes=boxes.astype(np.float32),
        boxes2d=boxes2d,
    )


def image_tensors(frame: CameraFrame) -> dict[str, Any]:
    """The model's inputs of one image: ``image`` (3,H,W) uint8 and ``intrinsic`` (3,3) float32."""
    return {
        "image": torch.from_numpy(frame.image).permute(2, 0, 1).contiguous(),
        "intrinsic": torch.from_numpy(frame.intrinsic.astype(np.float32)),
    }


@dataclass
class ImageTrainingSet(torch.utils.data.Dataset[dict[str, Any]]):
    """Training images: optional flip, then the model's targets (``targets(frame) -> dict``)."""

    source: Any  # a detector source (lt3d.detectors.data): len() and load(i, with_gt)
    targets: Callable[..., dict[str, Any]]
    flip: bool
    seed: int
    epoch: int = 0

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, i: int) -> dict[str, Any]:
        rng = np.random.default_rng([self.seed, self.epoch, int(i)])
        frame = self.source.load(int(i))
        if self.flip and rng.random() < 0.5:
            frame = flip_frame(frame)
        item = image_tensors(frame)
        item.update({k: torch.from_numpy(v) for k, v in self.targets(frame).items()})
        return item


@dataclass
class ImageInferenceSet(torch.utils.data.Dataset[dict[str, Any]]):
    """Images for detection, with their intrinsics and the image index."""

    source: Any  # a detector source (lt3d.detectors.data): len() and load(i, with_gt)
    indices: list[int]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> dict[str, Any]:
        i = self.indices[k]
        frame = self.source.load(i, with_gt=False)
        return {**image_tensors(frame), "index": torch.tensor(i)}


def collate_images(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Images, intrinsics and targets stacked (``stack_fields``)."""
    return stack_fields(items)

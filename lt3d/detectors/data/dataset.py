"""The torch ``Dataset`` over a LiDAR source, and batch collation.

Each item is deterministic in (seed, epoch, index) whatever the worker that loads it, so runs are
reproducible and a resumed run equals an uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from lt3d.detectors.config import AugmentConfig
from lt3d.detectors.data.augment import augment_frame
from lt3d.detectors.data.paste import PasteDatabase
from lt3d.detectors.ops.pillars import PillarGrid


def crop_points(points: np.ndarray, grid: PillarGrid) -> np.ndarray:
    """Points inside the grid's range (what the model would keep anyway; smaller batches)."""
    x0, y0, z0, x1, y1, z1 = grid.range_m
    keep = (
        (points[:, 0] >= x0)
        & (points[:, 0] < x1)
        & (points[:, 1] >= y0)
        & (points[:, 1] < y1)
        & (points[:, 2] >= z0)
        & (points[:, 2] < z1)
    )
    return points[keep]


@dataclass
class TrainingSet(torch.utils.data.Dataset[dict[str, Any]]):
    """Training frames: copy-paste, global augmentation, then the model's targets.

    Attributes:
        source: a LiDAR source with GT (``lt3d.detectors.data.sources``).
        targets: the model's target builder.
        grid: the model's pillar grid.
        augment: augmentation settings.
        paste_db: copy-paste database, or None.
        paste_per_class: (C,) objects to paste per class.
        seed: base seed.
    """

    source: Any  # a detector source (lt3d.detectors.data): len() and load(i, with_gt)
    targets: Callable[..., dict[str, Any]]
    grid: PillarGrid
    augment: AugmentConfig | None
    paste_db: PasteDatabase | None
    paste_per_class: np.ndarray | None
    seed: int
    epoch: int = 0

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, i: int) -> dict[str, Any]:
        rng = np.random.default_rng([self.seed, self.epoch, int(i)])
        frame = self.source.load(int(i))
        points, boxes, labels = frame.points, frame.boxes, frame.labels
        if self.paste_db is not None and self.paste_per_class is not None:
            points, boxes, labels = self.paste_db.paste(points, boxes, labels, self.paste_per_class, rng)
        if self.augment is not None:
            points, boxes = augment_frame(points, boxes, self.augment, rng)
        item = {"points": torch.from_numpy(crop_points(points, self.grid))}
        item.update({k: torch.from_numpy(v) for k, v in self.targets(boxes, labels).items()})
        return item


@dataclass
class InferenceSet(torch.utils.data.Dataset[dict[str, Any]]):
    """Frames for detection: points only, plus the index of the sample."""

    source: Any  # a detector source (lt3d.detectors.data): len() and load(i, with_gt)
    grid: PillarGrid
    indices: list[int]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> dict[str, Any]:
        i = self.indices[k]
        frame = self.source.load(i, with_gt=False)
        return {"points": torch.from_numpy(crop_points(frame.points, self.grid)), "index": torch.tensor(i)}


def stack_fields(items: list[dict[str, Any]], skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """Fixed-shape arrays stacked; ``pos_*`` arrays concatenated with a ``pos_batch`` index."""
    out: dict[str, Any] = {"batch_size": len(items)}
    for key in items[0]:
        if key in skip:
            continue
        if key.startswith("pos_"):
            out[key] = torch.cat([it[key] for it in items])
            if "pos_batch" not in out:
                out["pos_batch"] = torch.cat(
                    [torch.full((len(it[key]),), b, dtype=torch.long) for b, it in enumerate(items)]
                )
        else:
            out[key] = torch.stack([it[key] for it in items])
    return out


def collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Points concatenated with a ``batch_index``; the other fields as ``stack_fields``."""
    out = stack_fields(items, skip=("points",))
    out["points"] = torch.cat([it["points"] for it in items])
    out["batch_index"] = torch.cat(
        [torch.full((len(it["points"]),), b, dtype=torch.long) for b, it in enumerate(items)]
    )
    return out

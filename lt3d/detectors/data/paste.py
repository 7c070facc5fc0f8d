"""Ground-truth copy-paste (SECOND's database sampling): paste objects from other training
frames, with their points, into a frame; pasted boxes that overlap an existing or an earlier
pasted box in BEV are dropped, and the frame's own points inside a pasted box are removed.

Objects keep their position relative to the sensor of the frame they came from, so range and
point density stay plausible.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from lt3d.bev_iou import rotated_iou_bev
from lt3d.files import atomic_write_bytes
from lt3d.geometry import points_in_boxes_pairs
from lt3d.parallel import quiet_loader_worker_signals

if TYPE_CHECKING:
    from lt3d.detectors.data.sources import LidarSource
    from lt3d.taxonomy import Taxonomy


@dataclass(frozen=True)
class PasteDatabase:
    """Objects of the training split.

    Attributes:
        boxes: (O,9) object boxes (sensor frame of their own frame).
        labels: (O,) class indices.
        points: (P,5) the objects' points, object after object.
        offsets: (O+1,) start of each object's points in ``points``.
    """

    boxes: np.ndarray
    labels: np.ndarray
    points: np.ndarray
    offsets: np.ndarray

    @classmethod
    def build(
        cls,
        source: LidarSource,
        indices: list[int],
        min_points: int,
        classes: np.ndarray | None = None,
        workers: int = 0,
    ) -> PasteDatabase:
        """Collect the objects of ``classes`` (default: all) with at least ``min_points`` points,
        frame by frame in ``indices`` order (frames are read by ``workers`` loader processes).
        """
        import torch

        loader: Any = torch.utils.data.DataLoader(
            cast(Any, _ObjectsOfFrame(source, indices, min_points, classes)),  # a map-style dataset
            batch_size=None,
            worker_init_fn=quiet_loader_worker_signals,
            num_workers=workers,
        )
        boxes, labels, chunks = [], [], []
        for frame_boxes, frame_labels, frame_chunks in loader:
            boxes.extend(frame_boxes)
            labels.extend(frame_labels)
            chunks.extend(frame_chunks)
        counts = [0] + [len(c) for c in chunks]
        return cls(
            np.asarray(boxes, dtype=np.float32).reshape(-1, 9),
            np.asarray(labels, dtype=np.int64),
            np.concatenate(chunks) if chunks else np.zeros((0, 5), np.float32),
            np.cumsum(counts),
        )

    def save(self, path: Path, key: str = "") -> None:
        """Write the database with ``key`` (``database_key``: what it was built from)."""
        atomic_write_bytes(
            path,
            lambda tmp: np.savez(
                tmp, boxes=self.boxes, labels=self.labels, points=self.points, offsets=self.offsets, key=np.array(key)
            ),
            tmp_suffix=".npz",
        )

    @classmethod
    def load(cls, path: Path) -> PasteDatabase:
        with np.load(path) as data:
            return cls(data["boxes"], data["labels"], data["points"], data["offsets"])

    @staticmethod
    def built_from(path: Path, key: str) -> bool:
        """Whether the database at ``path`` exists, is readable and was built from ``key`` (a run
        folder's database from a failed start with other data or settings is rebuilt, not
        silently pasted from). Reads the key alone, not the arrays.
        """
        try:
            with np.load(path) as data:
                return "key" in data.files and str(data["key"]) == key
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return False

    def paste(
        self, points: np.ndarray, boxes: np.ndarray, labels: np.ndarray, per_class: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Paste ``per_class[c]`` objects of each class c (fewer where they collide).

        Returns new (points, boxes, labels): the pasted boxes appended after the frame's own.
        """
        picks = [
            rng.choice(np.flatnonzero(self.labels == c), size=n, replace=True)
            for c, n in enumerate(per_class)
            if n > 0 and (self.labels == c).any()
        ]
        if not picks:
            return points, boxes, labels
        cand = np.concatenate(picks)
        cand_boxes = self.boxes[cand]

        def bev(b: np.ndarray) -> np.ndarray:
            return b[:, [0, 1, 3, 4, 6]]

        clash = (
            rotated_iou_bev(bev(cand_boxes), bev(boxes)).max(axis=1) > 0 if len(boxes) else np.zeros(len(cand), bool)
        )
        self_iou = rotated_iou_bev(bev(cand_boxes), bev(cand_boxes))
        accepted: list[int] = []
        for k in range(len(cand)):
            if clash[k] or (accepted and self_iou[k, accepted].max() > 0):
                continue
            accepted.append(k)
        if not accepted:
            return points, boxes, labels
        chosen = cand[accepted]
        new_boxes = self.boxes[chosen]
        covered = np.zeros(len(points), dtype=bool)
        covered[points_in_boxes_pairs(points[:, :3], new_boxes[:, :3], new_boxes[:, 3:6], new_boxes[:, 6])[0]] = True
        pasted = [self.points[self.offsets[o] : self.offsets[o + 1]] for o in chosen]
        return (
            np.concatenate([points[~covered], *pasted]),
            np.concatenate([boxes, new_boxes]),
            np.concatenate([labels, self.labels[chosen]]),
        )


class _ObjectsOfFrame:
    """Map-style dataset: frame k -> its qualifying objects (boxes, labels, point chunks)."""

    def __init__(self, source: LidarSource, indices: list[int], min_points: int, classes: np.ndarray | None) -> None:
        self.source, self.indices, self.min_points, self.classes = source, indices, min_points, classes

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> tuple[list[np.ndarray], list[int], list[np.ndarray]]:
        frame = self.source.load(self.indices[k])
        frame_boxes, frame_labels = frame.gt()
        wanted = np.ones(len(frame_labels), np.bool_) if self.classes is None else np.isin(frame_labels, self.classes)
        if not wanted.any():
            return [], [], []
        point_index, box_index = points_in_boxes_pairs(
            frame.points[:, :3], frame_boxes[:, :3], frame_boxes[:, 3:6], frame_boxes[:, 6]
        )
        counts = np.bincount(box_index, minlength=len(frame_boxes))
        starts = np.concatenate([[0], np.cumsum(counts)])  # pairs come box by box
        chosen = np.flatnonzero((counts >= self.min_points) & wanted)
        return (
            [frame_boxes[j] for j in chosen],
            [int(frame_labels[j]) for j in chosen],
            [frame.points[point_index[starts[j] : starts[j + 1]]] for j in chosen],
        )


def paste_counts(taxonomy: Taxonomy, per_group: tuple[int, int, int]) -> np.ndarray:
    """Objects pasted per class from the (Many, Medium, Few) counts; taxonomies without groups
    use the Medium count for every class.
    """
    counts = np.full(len(taxonomy.classes), per_group[1], dtype=np.int64)
    for name, value in zip(("Many", "Medium", "Few"), per_group):
        for c in taxonomy.groups.get(name, ()):
            counts[taxonomy.index(c)] = value
    return counts


def database_key(source: LidarSource, min_points: int, classes: np.ndarray) -> str:
    """SHA-256 of what a paste database is built from: the source's samples and sweeps, the
    minimum points per object and the pasted classes.
    """
    import hashlib
    import json

    spec = {
        "samples": list(source.sample_tokens),
        "sweeps": getattr(source, "sweeps_used", None),
        "min_points": int(min_points),
        "classes": [int(c) for c in classes],
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()

"""Hierarchical multi-label targets: every box also supervises its coarse class and ``object``.

For nuScenes-LT3D the classifier has 22 outputs: 18 fine classes, then the 3 coarse classes
(vehicle, pedestrian, movable) and finally ``object``. At inference only the fine outputs give
boxes; the coarse ones can optionally be multiplied in (the LT3D supplement's variants).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from lt3d.taxonomy import ROOT_NAME, Taxonomy

if TYPE_CHECKING:
    import torch

INFERENCE_VARIANTS = ("fine", "object", "coarse", "both")


@dataclass(frozen=True)
class LabelSpace:
    """The classifier outputs of a detector.

    Attributes:
        names: output names: fine classes, then (with the hierarchy) coarse classes and ``object``.
        num_fine: number of fine classes (the first outputs).
        targets: (num_fine, T) int64 output indices each fine class lights (T = 1 without the
            hierarchy, 3 with it: fine, coarse, object).
        coarse_of: (num_fine,) index of each fine class's coarse output (-1 without the hierarchy).
        object_index: index of the ``object`` output (-1 without the hierarchy).
    """

    names: tuple[str, ...]
    num_fine: int
    targets: np.ndarray
    coarse_of: np.ndarray
    object_index: int

    @property
    def hierarchical(self) -> bool:
        return self.object_index >= 0

    @classmethod
    def build(cls, taxonomy: Taxonomy, hierarchy: bool) -> LabelSpace:
        fine = tuple(taxonomy.classes)
        if not hierarchy:
            return cls(fine, len(fine), np.arange(len(fine))[:, None], np.full(len(fine), -1), -1)
        coarse = tuple(taxonomy.coarse_classes)
        names = fine + coarse + (ROOT_NAME,)
        coarse_of = np.array([len(fine) + coarse.index(taxonomy.parent[c]) for c in fine], dtype=np.int64)
        obj = len(names) - 1
        targets = np.stack([np.arange(len(fine)), coarse_of, np.full(len(fine), obj)], axis=1)
        return cls(names, len(fine), targets, coarse_of, obj)


def combine_scores(probs: torch.Tensor, space: LabelSpace, variant: str) -> torch.Tensor:
    """Fine-class scores from (..., K, ...) output probabilities along axis 1 (torch tensors).

    ``fine``: the fine probability alone (the paper's default); ``object``: x P(object);
    ``coarse``: x P(coarse class); ``both``: x both.
    """
    if variant not in INFERENCE_VARIANTS:
        raise ValueError(f"inference variant must be one of {INFERENCE_VARIANTS}, got {variant!r}")
    fine = probs[:, : space.num_fine]
    if variant == "fine" or not space.hierarchical:
        return fine
    if variant in ("coarse", "both"):
        fine = fine * probs[:, list(space.coarse_of)]
    if variant in ("object", "both"):
        fine = fine * probs[:, space.object_index : space.object_index + 1]
    return fine

"""Class-balanced grouping and sampling (CBGS, Zhu et al. 2019) of training samples."""

from __future__ import annotations

import numpy as np


def cbgs_indices(sample_labels: list[np.ndarray], num_classes: int, rng: np.random.Generator) -> np.ndarray:
    """One CBGS epoch: for each class c, the samples containing c are drawn (with replacement)
    ``ratio_c * len(samples with c)`` times, ``ratio_c = (1 / C_present) / fraction_c``, where
    ``fraction_c`` is c's share of all (class, sample) memberships; so every present class appears
    in about the same number of drawn samples. Returns the shuffled union of the draws.

    Args:
        sample_labels: per sample, the class indices of its boxes.
        num_classes: number of classes.
        rng: the generator the draws and the shuffle come from.
    """
    members = [np.flatnonzero([(labels == c).any() for labels in sample_labels]) for c in range(num_classes)]
    present = [m for m in members if len(m)]
    if not present:
        return rng.permutation(len(sample_labels))
    total = sum(len(m) for m in present)
    draws = []
    for m in present:
        ratio = (1.0 / len(present)) / (len(m) / total)
        draws.append(rng.choice(m, size=int(round(ratio * len(m))), replace=True))
    return rng.permutation(np.concatenate(draws))


def epoch_indices(
    num_samples: int,
    sample_labels: list[np.ndarray] | None,
    num_classes: int,
    epoch: int,
    seed: int,
    balanced: bool,
    cap: int | None,
) -> np.ndarray:
    """The sample order of one epoch: deterministic in (seed, epoch), so a resumed run sees the
    same samples as an uninterrupted one. ``cap`` sets the samples drawn per epoch: a prefix of
    the list, or further shuffled passes when it is longer than the list.
    """
    rng = np.random.default_rng([seed, epoch, 7])

    if balanced and sample_labels is None:
        raise ValueError("epoch_indices: class-balanced sampling needs each sample's labels")

    def one_pass() -> np.ndarray:
        if balanced and sample_labels is not None:
            return cbgs_indices(sample_labels, num_classes, rng)
        return rng.permutation(num_samples)

    order = one_pass()
    while cap and len(order) < cap:
        order = np.concatenate([order, one_pass()])
    return order[:cap] if cap else order

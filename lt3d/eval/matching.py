"""Greedy nearest-untaken matching, the devkit's rule, compiled with numba.

The devkit matches each class's predictions in descending score order; each takes the nearest
*untaken* GT of its class in its own sample and is a TP if that distance is < the threshold.
Matching is independent per sample, so one pass over predictions sorted by (class, score) with one
``taken`` flag per GT and threshold reproduces it for every class at once (a GT can only be taken
by a prediction of an allowed class).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from lt3d.eval.inputs import EvalBoxes
from lt3d.parallel import map_row_chunks


@njit(cache=True, nogil=True, inline="always")
def _centre_distance(a, b, use_z):
    """BEV (or 3D) distance between two centre rows, with the devkit's operation order."""
    dx = a[0] - b[0]
    dy = a[1] - b[1]
    d2 = dx * dx + dy * dy
    if use_z:
        dz = a[2] - b[2]
        d2 += dz * dz
    return np.sqrt(d2)


@njit(cache=True, nogil=True)
def _greedy_kernel(pred_sample, pred_xyz, pred_label, pred_group, allowed, gt_offsets, gt_xyz, gt_label, thresholds,
                   use_z, n_groups):
    n_pred = pred_sample.shape[0]
    n_th = thresholds.shape[0]
    n_gt = gt_xyz.shape[0]
    match = np.full((n_th, n_pred), -1, dtype=np.int64)
    dist_out = np.full((n_th, n_pred), np.inf)
    taken = np.zeros((n_th, n_groups, n_gt), dtype=np.bool_)
    for p in range(n_pred):
        s = pred_sample[p]
        grp = pred_group[p]
        c = pred_label[p]
        start = gt_offsets[s]
        stop = gt_offsets[s + 1]
        for t in range(n_th):
            best = -1
            best_d = np.inf
            for g in range(start, stop):
                if not allowed[c, gt_label[g]]:
                    continue
                if taken[t, grp, g]:
                    continue
                d = _centre_distance(gt_xyz[g], pred_xyz[p], use_z)
                if d < best_d:
                    best_d = d
                    best = g
            if best >= 0 and best_d < thresholds[t]:
                taken[t, grp, best] = True
                match[t, p] = best
                dist_out[t, p] = best_d
    return match, dist_out


@njit(cache=True, nogil=True)
def _nearest_by_lca_kernel(pred_sample, pred_xyz, pred_label, gt_offsets, gt_xyz, gt_label, lca, use_z):
    n_pred = pred_sample.shape[0]
    out = np.full((n_pred, 3), np.inf)
    for p in range(n_pred):
        s = pred_sample[p]
        c = pred_label[p]
        # Minimum over siblings (LCA 1) and over every other class (LCA <= 2), kept in registers;
        # the minimum of the distances is the distance of the minimum, so one sqrt per level.
        best1 = np.inf
        best2 = np.inf
        for g in range(gt_offsets[s], gt_offsets[s + 1]):
            level = lca[c, gt_label[g]]
            if level == 0:
                continue
            d = _centre_distance(gt_xyz[g], pred_xyz[p], use_z)
            if d < best2:
                best2 = d
            if level == 1 and d < best1:
                best1 = d
        out[p, 1] = best1
        out[p, 2] = best2
    return out


def sample_offsets(gt: EvalBoxes, n_samples: int) -> np.ndarray:
    """(S+1,) start of each sample's GT rows (GT rows are grouped by sample)."""
    return np.r_[0, np.cumsum(np.bincount(gt.sample, minlength=n_samples))].astype(np.int64)


def greedy_match(pred: EvalBoxes, gt: EvalBoxes, n_samples: int, allowed: np.ndarray, thresholds: np.ndarray,
                 use_z: bool, group: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Greedy matching of predictions (in the given row order) to GT.

    Args:
        pred, gt: boxes; predictions are processed in their row order (``EvalInputs.pred`` is
            already in ranking order).
        n_samples: number of samples (GT offsets).
        allowed: (C, C) bool: allowed[i, j] says a class-i prediction may take class-j GT.
        thresholds: (T,) distance thresholds, metres.
        use_z: 3D centre distance instead of BEV.
        group: (P,) int independent matching groups (separate ``taken`` flags), default one.

    Returns:
        match (T,P) int64 GT row or -1, dist (T,P) float64 distance of the match (inf if none).
    """
    offsets = sample_offsets(gt, n_samples)
    group = np.zeros(len(pred), np.int64) if group is None else group.astype(np.int64)
    n_groups = int(group.max()) + 1 if len(group) else 1
    if len(pred) == 0:
        return np.full((len(thresholds), 0), -1, np.int64), np.full((len(thresholds), 0), np.inf)
    return _greedy_kernel(pred.sample, np.ascontiguousarray(pred.xyz), pred.label.astype(np.int64), group,
                          np.ascontiguousarray(allowed, dtype=np.bool_),
                          offsets, np.ascontiguousarray(gt.xyz), gt.label.astype(np.int64),
                          np.asarray(thresholds, dtype=np.float64), use_z, n_groups)


def nearest_other_class(pred: EvalBoxes, gt: EvalBoxes, n_samples: int, lca: np.ndarray, use_z: bool) -> np.ndarray:
    """(P,3) distance from each prediction to the nearest GT of another class at LCA <= level.

    Column 0 is inf (own class is not "other"), column 1 siblings, column 2 any other class.
    Other-class GT are never taken (many predictions may be ignored against one sibling GT).
    """
    if len(pred) == 0:
        return np.full((0, 3), np.inf)
    xyz, label = np.ascontiguousarray(pred.xyz), pred.label.astype(np.int64)
    offsets, gt_xyz, gt_label = sample_offsets(gt, n_samples), np.ascontiguousarray(gt.xyz), gt.label.astype(np.int64)
    lca = lca.astype(np.int64)

    def rows(lo: int, hi: int) -> np.ndarray:
        return _nearest_by_lca_kernel(pred.sample[lo:hi], xyz[lo:hi], label[lo:hi], offsets, gt_xyz, gt_label, lca,
                                      use_z)

    # Each prediction's distances are its own: row ranges run in parallel threads (nogil kernel).
    return np.concatenate(map_row_chunks(rows, len(pred)))

"""The greedy matcher's numba kernels (``lt3d.eval.matching`` calls them on large cases; importing
numba and initialising its CPU target costs about half a second, which small cases skip).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always")
def _centre_distance(a: np.ndarray, b: np.ndarray, use_z: bool) -> float:
    """BEV (or 3D) distance between two centre rows, with the devkit's operation order."""
    dx = a[0] - b[0]
    dy = a[1] - b[1]
    d2 = dx * dx + dy * dy
    if use_z:
        dz = a[2] - b[2]
        d2 += dz * dz
    result: float = np.sqrt(d2)
    return result


@njit(cache=True, nogil=True)
def greedy_kernel(
    pred_sample: np.ndarray,
    pred_xyz: np.ndarray,
    pred_label: np.ndarray,
    pred_group: np.ndarray,
    allowed: np.ndarray,
    gt_offsets: np.ndarray,
    gt_xyz: np.ndarray,
    gt_label: np.ndarray,
    thresholds: np.ndarray,
    use_z: bool,
    n_groups: int,
) -> tuple[np.ndarray, np.ndarray]:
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
def nearest_by_lca_kernel(
    pred_sample: np.ndarray,
    pred_xyz: np.ndarray,
    pred_label: np.ndarray,
    gt_offsets: np.ndarray,
    gt_xyz: np.ndarray,
    gt_label: np.ndarray,
    lca: np.ndarray,
    use_z: bool,
) -> np.ndarray:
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

"""Greedy nearest-untaken matching, the devkit's rule, in numpy for small cases and numba for large.

The devkit matches each class's predictions in descending score order; each takes the nearest
*untaken* GT of its class in its own sample and is a TP if that distance is < the threshold.
Matching is independent per sample, so one pass over predictions sorted by (class, score) with one
``taken`` flag per GT and threshold reproduces it for every class at once (a GT can only be taken
by a prediction of an allowed class).

Two implementations give identical results (both are tested against the devkit): the numba
kernels (``matching_kernels``), one prediction after another, and a numpy one that takes the
predictions in rounds, the r-th prediction of every (sample, taken-group[, class]) at once —
predictions of different such keys never compete for a GT, so only the order within a key
matters. numpy pays per round and per candidate pair; numba pays about half a second once per
process to import and initialise (the cached kernels need no compiling), so small cases — one
whole ``lt3d-fuse eval`` on a few hundred samples — run faster without it.
"""

from __future__ import annotations

import numpy as np

from lt3d.eval.inputs import EvalBoxes
from lt3d.parallel import map_row_chunks

# Cases with at most this many (prediction, candidate GT, threshold) evaluations use numpy while
# numba has not started in this process: the measured break-even against numba's start-up
# (bench_eval.py --sections matching: numpy ~9 ns a pair, numba ~2 ns plus 0.4 s once) is ~5e7.
NUMPY_MAX_PAIRS = 5e7
# Set once a numba kernel has run here: from then on numba is the faster choice at every size.
_numba_started = False
# "numpy" or "numba" forces one implementation (tests, benchmarks); None chooses as above.
BACKEND: str | None = None
# (prediction, GT) pairs per numpy block of the nearest-other-class search (bounds its arrays).
_BLOCK_PAIRS = 4_000_000


def sample_offsets(gt: EvalBoxes, n_samples: int) -> np.ndarray:
    """(S+1,) start of each sample's GT rows (GT rows are grouped by sample)."""
    result: np.ndarray = np.r_[0, np.cumsum(np.bincount(gt.sample, minlength=n_samples))].astype(np.int64)
    return result


def _use_numpy(n_pred: int, offsets: np.ndarray, n_thresholds: int) -> bool:
    global _numba_started
    if BACKEND is not None:
        return BACKEND == "numpy"
    most_gt = int(np.diff(offsets).max()) if len(offsets) > 1 else 0
    if not _numba_started and n_pred * most_gt * n_thresholds <= NUMPY_MAX_PAIRS:
        return True
    _numba_started = True
    return False


def _candidates(start: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, M) GT rows ``start[a] .. start[a] + count[a] - 1`` of each prediction (padded with 0)
    and the (A, M) mask of real ones.
    """
    width = int(count.max()) if len(count) else 0
    slot = np.arange(width)
    real = slot[None, :] < count[:, None]
    return np.where(real, start[:, None] + slot[None, :], 0), real


def _distances(gt_xyz: np.ndarray, gt_rows: np.ndarray, pred_xyz: np.ndarray, use_z: bool) -> np.ndarray:
    """(A, M) centre distances, with the kernels' (and the devkit's) operation order."""
    dx = gt_xyz[gt_rows, 0] - pred_xyz[:, None, 0]
    dy = gt_xyz[gt_rows, 1] - pred_xyz[:, None, 1]
    d2 = dx * dx + dy * dy
    if use_z:
        dz = gt_xyz[gt_rows, 2] - pred_xyz[:, None, 2]
        d2 += dz * dz
    result: np.ndarray = np.sqrt(d2)
    return result


def _greedy_numpy(
    pred: EvalBoxes,
    offsets: np.ndarray,
    gt: EvalBoxes,
    allowed: np.ndarray,
    thresholds: np.ndarray,
    use_z: bool,
    group: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    n_pred, n_th, n_samples = len(pred), len(thresholds), len(offsets) - 1
    match = np.full((n_th, n_pred), -1, np.int64)
    dist = np.full((n_th, n_pred), np.inf)
    n_groups = int(group.max()) + 1
    label, gt_label = pred.label.astype(np.int64), gt.label.astype(np.int64)
    n_cls = allowed.shape[0]
    # Predictions compete only within a sample and a taken-group; with a diagonal ``allowed``
    # only within a class too (a class-c prediction can take class-c GT alone), and then its
    # candidates are its class's GT of the sample: GT sorted by (sample, class), rows kept in
    # order within (so the first of equal distances is the kernel's).
    key = pred.sample * n_groups + group
    if np.array_equal(allowed, np.diag(np.diag(allowed))):
        key = key * n_cls + label
        gt_order = np.lexsort((gt_label, gt.sample))
        class_offsets = np.searchsorted((gt.sample * n_cls + gt_label)[gt_order], np.arange(n_samples * n_cls + 1))
        pred_cell = pred.sample * n_cls + label
        start, stop = class_offsets[pred_cell], class_offsets[pred_cell + 1]
    else:
        gt_order = np.arange(len(gt))
        start, stop = offsets[pred.sample], offsets[pred.sample + 1]
    order = np.argsort(key, kind="stable")  # row order kept within a key
    first = np.flatnonzero(np.r_[True, key[order][1:] != key[order][:-1]])
    rank = np.empty(n_pred, np.int64)
    rank[order] = np.arange(n_pred) - np.repeat(first, np.diff(np.r_[first, n_pred]))
    by_round = np.argsort(rank, kind="stable")
    bounds = np.searchsorted(rank[by_round], np.arange(int(rank.max()) + 2))
    taken = np.zeros((n_th, n_groups, len(gt)), dtype=bool)
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        rows = by_round[lo:hi]
        slots, eligible = _candidates(start[rows], stop[rows] - start[rows])
        if slots.shape[1] == 0:
            continue
        gt_rows = gt_order[slots]
        eligible &= allowed[label[rows][:, None], gt_label[gt_rows]]
        d = _distances(gt.xyz, gt_rows, pred.xyz[rows], use_z)
        grp = group[rows]
        for t in range(n_th):
            free = np.where(eligible & ~taken[t, grp[:, None], gt_rows], d, np.inf)
            best = np.argmin(free, axis=1)  # the first of equal distances, as the kernel's strict '<'
            best_d = free[np.arange(len(rows)), best]
            hit = best_d < thresholds[t]
            won = gt_rows[hit, best[hit]]
            taken[t, grp[hit], won] = True
            match[t, rows[hit]] = won
            dist[t, rows[hit]] = best_d[hit]
    return match, dist


def greedy_match(
    pred: EvalBoxes,
    gt: EvalBoxes,
    n_samples: int,
    allowed: np.ndarray,
    thresholds: np.ndarray,
    use_z: bool,
    group: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy matching of predictions (in the given row order) to GT.

    Args:
        pred: predictions, processed in their row order (``EvalInputs.pred`` is already in
            ranking order).
        gt: ground truth boxes.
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
    thresholds = np.asarray(thresholds, dtype=np.float64)
    allowed = np.ascontiguousarray(allowed, dtype=np.bool_)
    if len(pred) == 0:
        return np.full((len(thresholds), 0), -1, np.int64), np.full((len(thresholds), 0), np.inf)
    if _use_numpy(len(pred), offsets, len(thresholds)):
        return _greedy_numpy(pred, offsets, gt, allowed, thresholds, use_z, group)
    from lt3d.eval.matching_kernels import greedy_kernel

    return greedy_kernel(
        pred.sample,
        np.ascontiguousarray(pred.xyz),
        pred.label.astype(np.int64),
        group,
        allowed,
        offsets,
        np.ascontiguousarray(gt.xyz),
        gt.label.astype(np.int64),
        thresholds,
        use_z,
        int(group.max()) + 1,
    )


def _nearest_numpy(pred: EvalBoxes, offsets: np.ndarray, gt: EvalBoxes, lca: np.ndarray, use_z: bool) -> np.ndarray:
    out = np.full((len(pred), 3), np.inf)
    label, gt_label = pred.label.astype(np.int64), gt.label.astype(np.int64)
    block = max(1, _BLOCK_PAIRS // max(1, int(np.diff(offsets).max())))
    for lo in range(0, len(pred), block):
        rows = slice(lo, lo + block)
        start = offsets[pred.sample[rows]]
        gt_rows, real = _candidates(start, offsets[pred.sample[rows] + 1] - start)
        if gt_rows.shape[1] == 0:
            continue
        level = np.where(real, lca[label[rows][:, None], gt_label[gt_rows]], 0)
        d = _distances(gt.xyz, gt_rows, pred.xyz[rows], use_z)
        out[rows, 1] = np.where(level == 1, d, np.inf).min(axis=1)
        out[rows, 2] = np.where(level >= 1, d, np.inf).min(axis=1)
    return out


def nearest_other_class(pred: EvalBoxes, gt: EvalBoxes, n_samples: int, lca: np.ndarray, use_z: bool) -> np.ndarray:
    """(P,3) distance from each prediction to the nearest GT of another class at LCA <= level.

    Column 0 is inf (own class is not "other"), column 1 siblings, column 2 any other class.
    Other-class GT are never taken (many predictions may be ignored against one sibling GT).
    """
    if len(pred) == 0:
        return np.full((0, 3), np.inf)
    offsets = sample_offsets(gt, n_samples)
    lca = lca.astype(np.int64)
    if _use_numpy(len(pred), offsets, 1):
        return _nearest_numpy(pred, offsets, gt, lca, use_z)
    from lt3d.eval.matching_kernels import nearest_by_lca_kernel

    xyz, label = np.ascontiguousarray(pred.xyz), pred.label.astype(np.int64)
    gt_xyz, gt_label = np.ascontiguousarray(gt.xyz), gt.label.astype(np.int64)

    def rows(lo: int, hi: int) -> np.ndarray:
        return nearest_by_lca_kernel(
            pred.sample[lo:hi], xyz[lo:hi], label[lo:hi], offsets, gt_xyz, gt_label, lca, use_z
        )

    # Each prediction's distances are its own: row ranges run in parallel threads (nogil kernel).
    return np.concatenate(map_row_chunks(rows, len(pred)))

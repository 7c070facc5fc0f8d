"""The scene bootstrap's numba kernels: AP and TP errors of a ranked list whose predictions carry
integer weights (how many times their scene was drawn), without building the replicate.

A scene drawn k times contributes k copies of each of its samples; matching is per sample, so each
copy of a prediction has the prediction's own TP/FP flag and TP errors, and the copies of one
prediction sit next to each other in the ranking (equal scores). The plain evaluator's curves
(``lt3d.eval.accumulate``) are ``np.interp`` over the expanded list at 101 recall points. Only a
few points of the expanded list ever enter ``np.interp``: with K TPs before a recall point, the
last point with K TPs (its FP count is the weighted number of false positives ranked before the
(K+1)-th TP copy) and the next one (that TP copy). One pass over the weighted list finds them for
all 101 points, so a replicate costs one pass, whatever the weights.

``np.interp``'s rule, reproduced here: for x, the last point j with xp[j] <= x; x below xp[0] gives
the left value (fp[0]), x above xp[-1] the right value, x == xp[j] gives fp[j], and otherwise the
line from j to j+1, evaluated as ``slope * (x - xp[j]) + fp[j]``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

N_METRICS = 5


@njit(cache=True, nogil=True)
def _recall_counts(npos: int, grid: np.ndarray, out_k: np.ndarray) -> None:
    """out_k[g]: the largest K with K / npos <= grid[g] (TPs at or below that recall)."""
    for g in range(grid.shape[0]):
        k = int(np.floor(grid[g] * npos))
        while k > 0 and k / npos > grid[g]:
            k -= 1
        while (k + 1) / npos <= grid[g]:
            k += 1
        out_k[g] = k


@njit(cache=True, nogil=True)
def _walk(
    code: np.ndarray,
    score: np.ndarray,
    lo: int,
    hi: int,
    weights: np.ndarray,
    k_at: np.ndarray,
    fp_at: np.ndarray,
    prev_score: np.ndarray,
    next_score: np.ndarray,
) -> tuple[int, int, float]:
    """One pass over rows lo..hi (``code``: scene * 2 + is_tp, int32, so that the pass reads 4
    bytes a prediction): per recall point, the weighted FP count before the (K+1)-th TP copy, the
    score of the expanded element just before it and of that copy. Returns (total TP, total FP,
    score of the last weighted element).
    """
    n_grid = k_at.shape[0]
    tp = 0
    fp = 0
    gi = 0
    last = -1
    for i in range(lo, hi):
        c = code[i]
        w = weights[c >> 1]
        t = c & 1
        if t * w > 0:
            while gi < n_grid and k_at[gi] < tp + w:
                fp_at[gi] = fp
                next_score[gi] = score[i]
                prev_score[gi] = (score[last] if last >= 0 else np.nan) if k_at[gi] == tp else score[i]
                gi += 1
            tp += w
        # without branches: which scenes a replicate left out is random, a branch on it mispredicts
        fp += w * (1 - t)
        seen = w > 0
        last = i * seen + last * (1 - seen)
    last_score = score[last] if last >= 0 else np.nan
    for g in range(gi, n_grid):
        fp_at[g] = fp
        prev_score[g] = last_score
        next_score[g] = np.nan
    return tp, fp, last_score


@njit(cache=True, nogil=True)
def _line(x: float, x0: float, y0: float, x1: float, y1: float) -> float:
    if x == x0:
        return y0
    slope = (y1 - y0) / (x1 - x0)
    return slope * (x - x0) + y0


@njit(cache=True, nogil=True)
def _precision_at(x: float, k: int, fp: int, tp_total: int, npos: int, fp_total: int) -> float:
    """np.interp(x, rec, prec, right=0) of the expanded list at one recall point."""
    if k == 0:
        if fp > 0:  # FPs before the first TP: points at recall 0, precision 0
            return _line(x, 0.0, 0.0, 1.0 / npos, 1.0 / (fp + 1.0))
        return 1.0  # below the first point (a TP, precision 1): the left value
    if k < tp_total:
        return _line(x, k / npos, k / (fp + k), (k + 1.0) / npos, (k + 1.0) / (fp + k + 1.0))
    if k == tp_total and x == k / npos:
        return tp_total / (fp_total + tp_total)
    return 0.0


@njit(cache=True, nogil=True)
def _confidence_at(
    x: float, k: int, fp: int, tp_total: int, npos: int, prev_score: float, next_score: float, last_score: float
) -> float:
    """np.interp(x, rec, conf, right=0) of the expanded list at one recall point."""
    if k == 0:
        if fp > 0:
            return _line(x, 0.0, prev_score, 1.0 / npos, next_score)
        return next_score
    if k < tp_total:
        return _line(x, k / npos, prev_score, (k + 1.0) / npos, next_score)
    if k == tp_total and x == k / npos:
        return last_score
    return 0.0


@njit(cache=True, nogil=True)
def _ap(
    x_grid: np.ndarray,
    k_at: np.ndarray,
    fp_at: np.ndarray,
    tp_total: int,
    fp_total: int,
    npos: int,
    first: int,
    min_precision: float,
) -> float:
    acc = 0.0
    for g in range(first, x_grid.shape[0]):
        p = _precision_at(x_grid[g], k_at[g], fp_at[g], tp_total, npos, fp_total) - min_precision
        if p > 0:
            acc += p
    result: float = acc / (x_grid.shape[0] - first) / (1.0 - min_precision)
    return result


@njit(cache=True, nogil=True)
def segment_aps(
    code: np.ndarray,
    score: np.ndarray,
    seg_lo: np.ndarray,
    seg_hi: np.ndarray,
    seg_class: np.ndarray,
    counts: np.ndarray,
    npos_w: np.ndarray,
    x_grid: np.ndarray,
    first: int,
    min_precision: float,
) -> np.ndarray:
    """(R, G) AP of each segment (one class's ranked predictions at one threshold and LCA level)
    in each replicate; ``counts`` (R, S) how often each scene is drawn, ``npos_w`` (R, C) the
    weighted GT count per class.
    """
    n_rep, n_seg, n_grid = counts.shape[0], seg_lo.shape[0], x_grid.shape[0]
    out = np.zeros((n_rep, n_seg))
    k_at = np.empty(n_grid, np.int64)
    fp_at = np.empty(n_grid, np.int64)
    prev_score = np.empty(n_grid)
    next_score = np.empty(n_grid)
    for r in range(n_rep):
        for s in range(n_seg):
            npos = npos_w[r, seg_class[s]]
            if npos == 0 or seg_hi[s] == seg_lo[s]:
                continue
            _recall_counts(npos, x_grid, k_at)
            tp_total, fp_total, _ = _walk(
                code, score, seg_lo[s], seg_hi[s], counts[r], k_at, fp_at, prev_score, next_score
            )
            if tp_total > 0:
                out[r, s] = _ap(x_grid, k_at, fp_at, tp_total, fp_total, npos, first, min_precision)
    return out


@njit(cache=True, nogil=True)
def segment_tp_errors(
    code: np.ndarray,
    score: np.ndarray,
    errors: np.ndarray,
    seg_lo: np.ndarray,
    seg_hi: np.ndarray,
    seg_class: np.ndarray,
    counts: np.ndarray,
    npos_w: np.ndarray,
    x_grid: np.ndarray,
    first: int,
) -> np.ndarray:
    """(R, G, M) the devkit's ``calc_tp`` of each TP metric (``errors`` (N, M), NaN where a
    metric has no value) per segment and replicate: 1.0 where nothing is matched.
    """
    n_rep, n_seg, n_grid = counts.shape[0], seg_lo.shape[0], x_grid.shape[0]
    n_metrics = errors.shape[1]
    out = np.ones((n_rep, n_seg, n_metrics))
    k_at = np.empty(n_grid, np.int64)
    fp_at = np.empty(n_grid, np.int64)
    prev_score = np.empty(n_grid)
    next_score = np.empty(n_grid)
    conf = np.empty(n_grid)
    longest = 0
    for s in range(n_seg):
        longest = max(longest, seg_hi[s] - seg_lo[s])
    tp_score = np.empty(longest)
    tp_row = np.empty(longest, np.int64)
    tp_w = np.empty(longest, np.int64)
    c_first = np.empty(longest)
    c_last = np.empty(longest)
    for r in range(n_rep):
        weights = counts[r]
        for s in range(n_seg):
            npos = npos_w[r, seg_class[s]]
            if npos == 0 or seg_hi[s] == seg_lo[s]:
                continue
            _recall_counts(npos, x_grid, k_at)
            tp_total, fp_total, last_score = _walk(
                code, score, seg_lo[s], seg_hi[s], weights, k_at, fp_at, prev_score, next_score
            )
            if tp_total == 0:
                continue
            last = 0
            for g in range(n_grid):
                conf[g] = _confidence_at(
                    x_grid[g], k_at[g], fp_at[g], tp_total, npos, prev_score[g], next_score[g], last_score
                )
                if conf[g] != 0:
                    last = g
            if last < first:
                continue
            n_tp = 0
            for i in range(seg_lo[s], seg_hi[s]):
                w = weights[code[i] >> 1]
                if w > 0 and code[i] & 1:
                    tp_score[n_tp] = score[i]
                    tp_row[n_tp] = i
                    tp_w[n_tp] = w
                    n_tp += 1
            for m in range(n_metrics):
                # cummean over the TP copies: after the first and after the last copy of each TP
                total = 0.0
                count = 0
                for j in range(n_tp):
                    e = errors[tp_row[j], m]
                    if np.isnan(e):
                        c_first[j] = total / count if count > 0 else 0.0
                        c_last[j] = c_first[j]
                    else:
                        c_first[j] = (total + e) / (count + 1)
                        total += tp_w[j] * e
                        count += tp_w[j]
                        c_last[j] = total / count
                if count == 0:  # every error NaN: the devkit's cummean gives ones
                    continue
                acc = 0.0
                for g in range(first, last + 1):
                    # np.interp(conf, TP scores ascending, cummean reversed): the first TP (rank
                    # order) whose score <= conf, at its first copy, and the TP copy before it
                    q_lo, q_hi = 0, n_tp
                    while q_lo < q_hi:
                        mid = (q_lo + q_hi) // 2
                        if tp_score[mid] <= conf[g]:
                            q_hi = mid
                        else:
                            q_lo = mid + 1
                    q = q_lo
                    if q == n_tp:
                        value = c_last[n_tp - 1]
                    elif q == 0:
                        value = c_first[0]
                    else:
                        value = _line(conf[g], tp_score[q], c_first[q], tp_score[q - 1], c_last[q - 1])
                    acc += value
                out[r, s, m] = acc / (last + 1 - first)
    return out

"""COCO greedy matching of 2D detections to GT within each (image, class), at every IoU threshold.

The rule is pycocotools' ``COCOeval.evaluateImg`` for boxes without crowd or ignore flags: the
detections of an (image, class), by descending score (ties in input order) and at most
``max_dets`` of them, each take the not-yet-matched GT of highest IoU, if that IoU is at least the
threshold (capped at 1 - 1e-10); of GT tied at that IoU the later one in input order wins, as in
pycocotools' loop. IoU is computed as its ``bbIou`` does, from (x, y, w, h), in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from lt3d.eval.image.inputs import ImageBoxes

# pycocotools' default thresholds, built with the same expressions so the floats are identical.
IOU_THRESHOLDS = np.linspace(0.5, 0.95, int(np.round((0.95 - 0.5) / 0.05)) + 1, endpoint=True)
MAX_DETS = 100


@njit(cache=True, nogil=True)
def _coco_match_kernel(
    pred_offsets: np.ndarray,
    pred_xywh: np.ndarray,
    gt_offsets: np.ndarray,
    gt_xywh: np.ndarray,
    thresholds: np.ndarray,
    max_dets: int,
) -> tuple[np.ndarray, np.ndarray]:
    n_pred = pred_xywh.shape[0]
    n_thr = thresholds.shape[0]
    matched = np.zeros((n_thr, n_pred), dtype=np.bool_)
    kept = np.zeros(n_pred, dtype=np.bool_)
    for g in range(pred_offsets.shape[0] - 1):
        p0 = pred_offsets[g]
        p1 = min(pred_offsets[g + 1], p0 + max_dets)
        q0 = gt_offsets[g]
        q1 = gt_offsets[g + 1]
        for d in range(p0, p1):
            kept[d] = True
        nd = p1 - p0
        ng = q1 - q0
        if nd == 0 or ng == 0:
            continue
        ious = np.zeros((nd, ng))
        for j in range(ng):
            gx, gy, gw, gh = gt_xywh[q0 + j, 0], gt_xywh[q0 + j, 1], gt_xywh[q0 + j, 2], gt_xywh[q0 + j, 3]
            ga = gw * gh
            for i in range(nd):
                dx, dy, dw, dh = pred_xywh[p0 + i, 0], pred_xywh[p0 + i, 1], pred_xywh[p0 + i, 2], pred_xywh[p0 + i, 3]
                w = min(dw + dx, gw + gx) - max(dx, gx)
                if w <= 0:
                    continue
                h = min(dh + dy, gh + gy) - max(dy, gy)
                if h <= 0:
                    continue
                inter = w * h
                ious[i, j] = inter / (dw * dh + ga - inter)
        taken = np.zeros(ng, dtype=np.bool_)
        for t in range(n_thr):
            taken[:] = False
            for i in range(nd):
                best = min(thresholds[t], 1 - 1e-10)
                m = -1
                for j in range(ng):
                    if taken[j]:
                        continue
                    if ious[i, j] < best:
                        continue
                    best = ious[i, j]
                    m = j
                if m >= 0:
                    taken[m] = True
                    matched[t, p0 + i] = True
    return matched, kept


@dataclass(frozen=True)
class MatchResult:
    """Per prediction (in the order of ``pred``): ``matched`` (T,N) a TP at each IoU threshold;
    ``kept`` (N,) among the top ``max_dets`` of its (image, class).
    """

    pred: ImageBoxes
    matched: np.ndarray
    kept: np.ndarray
    thresholds: np.ndarray


def _xywh(xyxy: np.ndarray) -> np.ndarray:
    return np.concatenate([xyxy[:, :2], xyxy[:, 2:] - xyxy[:, :2]], axis=1)


def group_order(boxes: ImageBoxes, num_classes: int, by_score: bool) -> tuple[np.ndarray, np.ndarray]:
    """Row order grouped by (image, class), then by descending score (predictions) or input order
    (GT); and the group key of each ordered row.
    """
    key = boxes.image * num_classes + boxes.label
    order = np.lexsort((boxes.order, -boxes.score, key) if by_score else (boxes.order, key))
    return order, key[order]


def match_images(
    pred: ImageBoxes,
    gt: ImageBoxes,
    num_images: int,
    num_classes: int,
    thresholds: np.ndarray = IOU_THRESHOLDS,
    max_dets: int = MAX_DETS,
) -> MatchResult:
    """Greedy-match every (image, class) group; results are returned in ``pred``'s row order."""
    groups = np.arange(num_images * num_classes + 1)
    p_order, p_key = group_order(pred, num_classes, by_score=True)
    g_order, g_key = group_order(gt, num_classes, by_score=False)
    matched_sorted, kept_sorted = _coco_match_kernel(
        np.searchsorted(p_key, groups),
        np.ascontiguousarray(_xywh(pred.xyxy[p_order])),
        np.searchsorted(g_key, groups),
        np.ascontiguousarray(_xywh(gt.xyxy[g_order])),
        np.asarray(thresholds, dtype=np.float64),
        max_dets,
    )
    matched = np.zeros_like(matched_sorted)
    kept = np.zeros_like(kept_sorted)
    matched[:, p_order] = matched_sorted
    kept[p_order] = kept_sorted
    return MatchResult(pred, matched, kept, np.asarray(thresholds, dtype=np.float64))

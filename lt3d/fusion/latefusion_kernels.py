"""The late-fusion matcher's per-camera kernel (numba): the assignment gain of every (projected
LiDAR box, 2D box) pair of one camera, compacted to the rows and columns that have a positive gain.

A pair's gain (<= 0: no match) follows ``LateFusion.match_mode``: ``iou`` and ``class_iou``
(same-class pairs only) give IoU - ``iou_threshold`` above the threshold; ``class_relaxed`` gives
max(IoU, IoA of the 2D box, ``centre_inside_score`` where the 2D box's centre lies in the
projected box) - ``MIN_MATCH_SCORE`` for compatible pairs with IoU >= ``relaxed_iou``, IoA >=
``min_ioa_2d`` or the centre inside. Called once per camera, it replaces a dozen small numpy
calls whose overhead dominated the matching at val scale (tests/test_latefusion_kernels.py holds
it to a whole-matrix numpy reference, bit for bit).
"""

from __future__ import annotations

import numpy as np
from numba import njit

MODE_IOU, MODE_CLASS_IOU, MODE_CLASS_RELAXED = 0, 1, 2


@njit(cache=True, nogil=True)
def camera_gain_kernel(
    proj: np.ndarray,
    det_box: np.ndarray,
    box_label: np.ndarray,
    det_label: np.ndarray,
    compatible: np.ndarray,
    mode: int,
    iou_threshold: float,
    relaxed_iou: float,
    min_ioa: float,
    use_centre: bool,
    centre_score: float,
    min_match_score: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P,4) projected boxes x (D,4) 2D boxes (x1, y1, x2, y2) of one camera, their label codes
    and the (C,C) class compatibility -> (the gains of the rows and columns with any gain > 0, those
    rows, those columns); a gain <= 0 is no match.
    """
    n_p, n_d = proj.shape[0], det_box.shape[0]
    gain = np.zeros((n_p, n_d))
    row_any = np.zeros(n_p, np.bool_)
    col_any = np.zeros(n_d, np.bool_)
    for i in range(n_p):
        ax1, ay1, ax2, ay2 = proj[i, 0], proj[i, 1], proj[i, 2], proj[i, 3]
        area_a = max(ax2 - ax1, 0.0) * max(ay2 - ay1, 0.0)
        for j in range(n_d):
            if mode != MODE_IOU and not compatible[box_label[i], det_label[j]]:
                continue
            bx1, by1, bx2, by2 = det_box[j, 0], det_box[j, 1], det_box[j, 2], det_box[j, 3]
            iw = min(ax2, bx2) - max(ax1, bx1)
            ih = min(ay2, by2) - max(ay1, by1)
            inter = max(iw, 0.0) * max(ih, 0.0)
            area_b = max(bx2 - bx1, 0.0) * max(by2 - by1, 0.0)
            union = area_a + area_b - inter
            iou = inter / union if union > 0 else 0.0
            if mode != MODE_CLASS_RELAXED:
                g = iou - iou_threshold if iou > iou_threshold else 0.0
            else:
                ioa = inter / area_b if area_b > 0 else 0.0
                inside = False
                if use_centre:
                    cx, cy = (bx1 + bx2) / 2, (by1 + by2) / 2
                    inside = cx >= ax1 and cx <= ax2 and cy >= ay1 and cy <= ay2
                g = 0.0
                if iou >= relaxed_iou or ioa >= min_ioa or inside:
                    score = max(max(iou, ioa), centre_score if inside else 0.0)
                    g = score - min_match_score
            if g > 0:
                gain[i, j] = g
                row_any[i] = True
                col_any[j] = True
    rows = np.flatnonzero(row_any)
    cols = np.flatnonzero(col_any)
    sub = np.empty((len(rows), len(cols)))
    for a in range(len(rows)):
        for b in range(len(cols)):
            sub[a, b] = gain[rows[a], cols[b]]
    return sub, rows, cols

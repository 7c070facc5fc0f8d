"""Rotated bird's-eye-view IoU and NMS on numpy arrays (vectorised polygon clipping).

Boxes are (x, y, length, width, yaw): centre (m), extent along and across the heading (m), heading
(rad about +z). The intersection of two rotated rectangles is a convex polygon found by clipping
one rectangle with the four half-planes of the other (Sutherland-Hodgman), done for all candidate
pairs at once; pairs whose circumscribed circles are apart are never clipped.
"""

from __future__ import annotations

import numpy as np

MAX_VERTICES = 9  # 4 + one per clipping half-plane, plus slack


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """(N,5) BEV boxes -> (N,4,2) corners, counter-clockwise."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    sx = np.array([0.5, -0.5, -0.5, 0.5])
    sy = np.array([0.5, 0.5, -0.5, -0.5])
    lx, ly = boxes[:, 2:3] * sx, boxes[:, 3:4] * sy
    c, s = np.cos(boxes[:, 4:5]), np.sin(boxes[:, 4:5])
    return np.stack([boxes[:, :1] + c * lx - s * ly, boxes[:, 1:2] + s * lx + c * ly], axis=-1)


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    result: np.ndarray = (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
        b[..., 0] - o[..., 0]
    )
    return result


def _intersection_area(poly_a: np.ndarray, poly_b: np.ndarray) -> np.ndarray:
    """(K,4,2) x (K,4,2) counter-clockwise rectangles -> (K,) intersection areas."""
    k = len(poly_a)
    rows = np.arange(k)
    pts = np.zeros((k, MAX_VERTICES, 2))
    pts[:, :4] = poly_a
    count = np.full(k, 4)
    for e in range(4):
        p, q = poly_b[:, e], poly_b[:, (e + 1) % 4]
        out = np.zeros_like(pts)
        n_out = np.zeros(k, dtype=np.int64)
        side = _cross(p[:, None], q[:, None], pts)  # >= 0: inside (left of the CCW edge)
        for i in range(MAX_VERTICES - 1):
            valid = i < count
            j = np.where(i + 1 < count, i + 1, 0)
            cur, nxt = pts[:, i], pts[rows, j]
            s_cur, s_nxt = side[:, i], side[rows, j]
            in_cur, in_nxt = s_cur >= 0, s_nxt >= 0
            emit_cur = valid & in_cur
            out[rows[emit_cur], n_out[emit_cur]] = cur[emit_cur]
            n_out += emit_cur
            crosses = valid & (in_cur != in_nxt)
            denom = np.where(crosses, s_cur - s_nxt, 1.0)
            t = (s_cur / denom)[:, None]
            inter = cur + t * (nxt - cur)
            out[rows[crosses], np.minimum(n_out[crosses], MAX_VERTICES - 1)] = inter[crosses]
            n_out += crosses
        pts, count = out, np.minimum(n_out, MAX_VERTICES - 1)
    idx = np.arange(MAX_VERTICES)
    nxt_idx = np.where(idx[None] + 1 < count[:, None], idx[None] + 1, 0)
    x, y = pts[..., 0], pts[..., 1]
    terms = x * np.take_along_axis(y, nxt_idx, 1) - np.take_along_axis(x, nxt_idx, 1) * y
    terms = np.where(idx[None] < count[:, None], terms, 0.0)
    return np.where(count >= 3, 0.5 * np.abs(terms.sum(axis=1)), 0.0)


def _overlap_pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (ia, ib) of boxes whose circumscribed circles meet (the only pairs that can overlap)."""
    ra = 0.5 * np.hypot(a[:, 2], a[:, 3])
    rb = 0.5 * np.hypot(b[:, 2], b[:, 3])
    dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    rows, cols = np.nonzero(dist < ra[:, None] + rb[None, :])
    return rows, cols


def _pair_iou(a: np.ndarray, b: np.ndarray, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """(K,) BEV IoU of the pairs (a[ia], b[ib])."""
    inter = _intersection_area(bev_corners(a[ia]), bev_corners(b[ib]))
    union = a[ia, 2] * a[ia, 3] + b[ib, 2] * b[ib, 3] - inter
    result: np.ndarray = np.clip(inter / np.maximum(union, 1e-12), 0.0, 1.0)
    return result


def rotated_iou_bev(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise BEV IoU of rotated boxes.

    Args:
        a: (N,5) boxes x, y, length, width, yaw.
        b: (M,5) boxes.

    Returns:
        (N,M) float64 IoU in [0, 1].
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 5)
    iou = np.zeros((len(a), len(b)))
    if not len(a) or not len(b):
        return iou
    ia, ib = _overlap_pairs(a, b)
    if len(ia):
        iou[ia, ib] = _pair_iou(a, b, ia, ib)
    return iou


def _greedy(order_len: int, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """Greedy suppression over positions 0..order_len-1 (best first): position ib is suppressed by
    ia < ib when the pair (ia, ib) is listed and ia survives. Returns the surviving positions.
    """
    suppressed = np.zeros(order_len, dtype=bool)
    # The pairs grouped by their better box: one slice of victims per position.
    by_first = np.argsort(ia, kind="stable")
    ia, ib = ia[by_first], ib[by_first]
    starts = np.searchsorted(ia, np.arange(order_len + 1))
    for i in np.flatnonzero(starts[1:] > starts[:-1]):  # the positions with victims, best first
        if not suppressed[i]:
            suppressed[ib[starts[i] : starts[i + 1]]] = True
    return np.flatnonzero(~suppressed)


def nms_per_class(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, iou_threshold: float) -> np.ndarray:
    """NMS within each class only, never across classes (LT3D's prescription: a box of a rare
    class is not suppressed by an overlapping box of a common one). Returns kept indices sorted
    by descending score (equal scores: lower label, then lower index, first).

    All classes are done in one pass: the IoU is computed only for pairs of the same class whose
    circumscribed circles meet, and one greedy sweep over the score order suppresses within those
    pairs, which is exactly a greedy NMS run class by class.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    scores, labels = np.asarray(scores), np.asarray(labels)
    order = np.lexsort((np.arange(len(scores)), labels, -scores))
    if not len(order):
        return order.astype(np.int64)
    b, lab = boxes[order], labels[order]
    ia, ib = _overlap_pairs(b, b)
    better = (ia < ib) & (lab[ia] == lab[ib])  # position ia outranks ib: only it can suppress ib
    ia, ib = ia[better], ib[better]
    over = _pair_iou(b, b, ia, ib) > iou_threshold if len(ia) else np.zeros(0, dtype=bool)
    result: np.ndarray = order[_greedy(len(order), ia[over], ib[over])].astype(np.int64)
    return result


def axis_snapped_rects(boxes: np.ndarray) -> np.ndarray:
    """(N,5) BEV boxes -> (N,4) axis-aligned rectangles (x0, y0, x1, y1) after snapping each yaw
    to the nearest axis (0 or pi/2), as SECOND's and mmdet3d's anchor assigners do.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    yaw = np.abs(np.mod(boxes[:, 4] + np.pi / 2, np.pi) - np.pi / 2)  # in [0, pi/2]
    swap = yaw > np.pi / 4
    dx = np.where(swap, boxes[:, 3], boxes[:, 2]) / 2
    dy = np.where(swap, boxes[:, 2], boxes[:, 3]) / 2
    return np.stack([boxes[:, 0] - dx, boxes[:, 1] - dy, boxes[:, 0] + dx, boxes[:, 1] + dy], axis=1)


def rect_iou(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """IoU of axis-aligned rectangles (..., 4) x (..., 4), broadcasting (x0, y0, x1, y1)."""
    w = np.clip(np.minimum(pa[..., 2], pb[..., 2]) - np.maximum(pa[..., 0], pb[..., 0]), 0, None)
    h = np.clip(np.minimum(pa[..., 3], pb[..., 3]) - np.maximum(pa[..., 1], pb[..., 1]), 0, None)
    inter = w * h
    area_a = (pa[..., 2] - pa[..., 0]) * (pa[..., 3] - pa[..., 1])
    area_b = (pb[..., 2] - pb[..., 0]) * (pb[..., 3] - pb[..., 1])
    result: np.ndarray = inter / np.maximum(area_a + area_b - inter, 1e-12)
    return result

"""The Argoverse 2 detection metric (AP, ATE, ASE, AOE, CDS), as ``av2.evaluation.detection.eval``.

Reproduces av2 0.3.6 ``evaluate(dts, gts, cfg)`` with ``eval_only_roi_instances=False``: per sweep
and category, detections sorted by score are capped to the first ``max_dets`` within range (3D
norm < ``max_range_m``); each picks its nearest evaluated GT (3D centre distance) and only the
first detection that picks a GT can be its TP; AP uses the VOC precision envelope at 101 recall
points including 0; TP errors come from the 2 m matches; CDS = AP * mean(1 - ATE/2, 1 - ASE,
1 - AOE/pi); the average row is the plain mean over classes; everything rounded to 3 decimals.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from lt3d.tables.table import Table, table_quaternions

AV2_THRESHOLDS_M = (0.5, 1.0, 2.0, 4.0)
AV2_TP_THRESHOLD_M = 2.0
NUM_DECIMALS = 3
EPS = np.finfo(float).eps


@njit(cache=True, nogil=True)
def _assign_kernel(
    dt_group: np.ndarray, dt_xyz: np.ndarray, gt_offsets: np.ndarray, gt_xyz: np.ndarray, n_gt: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each detection's nearest GT in its group, and whether it is the first to pick that GT."""
    n = dt_group.shape[0]
    nearest = np.full(n, -1, dtype=np.int64)
    dist = np.full(n, np.inf)
    first = np.zeros(n, dtype=np.bool_)
    claimed = np.zeros(n_gt, dtype=np.bool_)
    for i in range(n):
        grp = dt_group[i]
        if grp < 0:
            continue
        best = -1
        best_d = np.inf
        for g in range(gt_offsets[grp], gt_offsets[grp + 1]):
            dx = dt_xyz[i, 0] - gt_xyz[g, 0]
            dy = dt_xyz[i, 1] - gt_xyz[g, 1]
            dz = dt_xyz[i, 2] - gt_xyz[g, 2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if d < best_d:
                best_d = d
                best = g
        if best >= 0:
            nearest[i] = best
            dist[i] = best_d
            if not claimed[best]:
                claimed[best] = True
                first[i] = True
    return nearest, dist, first


def _yaw_av2(quat_wxyz: np.ndarray) -> np.ndarray:
    import warnings

    from scipy.spatial.transform import Rotation

    if len(quat_wxyz) == 0:
        return np.zeros(0)
    with warnings.catch_warnings():
        # scipy's "Gimbal lock detected" for a box pitched by 90 degrees: av2 computes the same
        # angles the same way, and the warning tells a user of our CLI nothing
        warnings.simplefilter("ignore", UserWarning)
        result: np.ndarray = Rotation.from_quat(quat_wxyz[:, [1, 2, 3, 0]]).as_euler("xyz")[:, 2]
        return result


def _wrap_angles(angles: np.ndarray, period: float = np.pi) -> np.ndarray:
    angles = np.abs(angles)
    divs, mods = np.divmod(angles, period)
    result: np.ndarray = np.where(divs != 0, period - mods, angles)
    return result


def _sweep_keys(table: Table) -> tuple[np.ndarray, np.ndarray]:
    """(log_id, timestamp_ns) sort keys: columns when present, else split from the sample token."""
    if table.has("log_id") and table.has("timestamp_ns"):
        return table.col("log_id").astype(str), table.col("timestamp_ns").astype(np.int64)
    parts = np.char.rpartition(table.col("sample_token").astype(str), ":")
    ts = np.array([int(t) if t.isdigit() else 0 for t in parts[:, 2]], dtype=np.int64)
    return parts[:, 0], ts


def _evaluated_gt(
    gt: Table, group: np.ndarray, n_groups: int, max_range_m: float, in_roi: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """GT rows evaluated (in range, with points, of an evaluated class) grouped by sweep x class,
    and the (G+1,) group offsets into them.
    """
    xyz = np.stack([gt.col(c).astype(np.float64) for c in ("x", "y", "z")], axis=1).reshape(-1, 3)
    pts = gt.col("num_lidar_pts").astype(np.int64) if gt.has("num_lidar_pts") else np.ones(len(gt), np.int64)
    keep = (np.linalg.norm(xyz, axis=1) < max_range_m) & (pts > 0) & (group >= 0)
    if in_roi is not None:
        keep &= in_roi
    rows = np.flatnonzero(keep)
    rows = rows[np.argsort(group[rows], kind="stable")]
    offsets = np.r_[0, np.cumsum(np.bincount(group[rows], minlength=n_groups))].astype(np.int64)
    return rows, offsets


def _ranked_detections(
    pred: Table, group: np.ndarray, max_range_m: float, cap: int, in_roi: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detections in av2's order and which of them are evaluated.

    av2 sorts by (log_id, timestamp_ns, category), then by score inside each sweep x category, and
    in each group evaluates in-range detections up to the first one past the cap; with ROI
    pruning, of those only the ones in the ROI (the cap counts in-range detections, in the ROI or
    not: av2 applies it after, and independently of, the ROI mask).

    Returns:
        frame_order (N,) the (log, timestamp, category) order; ranked (N,) the per-group score order;
        evaluated (N,) bool over ``ranked``.
    """
    xyz = np.stack([pred.col(c).astype(np.float64) for c in ("x", "y", "z")], axis=1).reshape(-1, 3)
    score = pred.col("score").astype(np.float64)
    log_ids, stamps = _sweep_keys(pred)
    frame_order = np.lexsort((pred.col("label").astype(str), stamps, log_ids))
    ranked = frame_order[np.lexsort((-score[frame_order], group[frame_order]))]
    in_range = np.linalg.norm(xyz[ranked], axis=1) < max_range_m
    grp = group[ranked]
    if len(ranked) == 0:
        return frame_order, ranked, np.zeros(0, bool)
    starts = np.r_[True, grp[1:] != grp[:-1]]
    seg = np.cumsum(starts) - 1
    cum = np.cumsum(in_range)
    cum_in_group = cum - np.r_[0, cum][np.flatnonzero(starts)][seg]
    over = cum_in_group > cap
    first_over = np.full(seg.max() + 1, np.iinfo(np.int64).max)
    np.minimum.at(first_over, seg[over], np.flatnonzero(over))
    evaluated = in_range & (np.arange(len(ranked)) < first_over[seg]) & (grp >= 0)
    if in_roi is not None:
        evaluated &= in_roi[ranked]
    return frame_order, ranked, evaluated


def _average_precision(is_tp: np.ndarray, num_gts: int) -> float:
    """VOC envelope, 101 recall points including 0 (av2 ``compute_average_precision``)."""
    if len(is_tp) == 0:
        return 0.0
    cum_tp = np.cumsum(is_tp)
    cum_fp = np.cumsum(~is_tp)
    precision = np.maximum.accumulate((cum_tp / (cum_tp + cum_fp + EPS))[::-1])[::-1]
    return float(np.mean(np.interp(np.linspace(0, 1, 101), cum_tp / num_gts, precision, right=0)))


def _tp_errors(
    dt_xyz: np.ndarray, gt_xyz: np.ndarray, dt_lwh: np.ndarray, gt_lwh: np.ndarray, dt_q: np.ndarray, gt_q: np.ndarray
) -> np.ndarray:
    """Mean ATE (3D, m), ASE (1 - min/max volume ratio) and AOE (rad) of matched pairs."""
    ate = np.linalg.norm(dt_xyz - gt_xyz, axis=1)
    ase = 1 - np.prod(np.minimum(dt_lwh, gt_lwh), axis=1) / np.prod(np.maximum(dt_lwh, gt_lwh), axis=1)
    aoe = _wrap_angles(_yaw_av2(dt_q) - _yaw_av2(gt_q))
    return np.array([ate.mean(), ase.mean(), aoe.mean()])


def evaluate_av2(
    gt: Table,
    pred: Table,
    classes: tuple[str, ...],
    max_range_m: float = 50.0,
    max_dets_per_class: int = 100,
    gt_in_roi: np.ndarray | None = None,
    pred_in_roi: np.ndarray | None = None,
) -> dict[str, dict[str, float]]:
    """AV2 metrics per class plus ``AVERAGE_METRICS`` (rounded to 3 decimals, as av2 does).

    Args:
        gt: Boxes3D ground truth, ego frame; ``num_lidar_pts`` holds ``num_interior_pts``.
        pred: Boxes3D detections, ego frame.
        classes: the categories evaluated (AV2's 26).
        max_range_m: boxes farther from the ego vehicle are not evaluated.
        max_dets_per_class: the most detections per class and sweep, by score.
        gt_in_roi: (N,) bool over the GT rows, the boxes in the region of interest
            (``lt3d.eval.av2_roi.roi_mask``): av2's ``eval_only_roi_instances``.
        pred_in_roi: the same over the prediction rows.
    """
    cls_index = {c: i for i, c in enumerate(classes)}
    sweeps: dict[str, int] = {}
    for token in list(gt.col("sample_token").astype(str)) + list(pred.col("sample_token").astype(str)):
        sweeps.setdefault(token, len(sweeps))
    n_cls = len(classes)

    def group_ids(table: Table) -> np.ndarray:
        sweep = np.array([sweeps[t] for t in table.col("sample_token").astype(str)], dtype=np.int64)
        label = np.array([cls_index.get(c, -1) for c in table.col("label").astype(str)], dtype=np.int64)
        return np.where(label >= 0, sweep * n_cls + label, -1)

    gt_group = group_ids(gt)
    gt_rows, gt_offsets = _evaluated_gt(gt, gt_group, len(sweeps) * n_cls, max_range_m, gt_in_roi)
    dt_group = group_ids(pred)
    frame_order, ranked, evaluated = _ranked_detections(pred, dt_group, max_range_m, max_dets_per_class, pred_in_roi)

    def box(t: Table, rows: np.ndarray) -> np.ndarray:
        stacked: np.ndarray = np.stack(
            [t.col(c).astype(np.float64) for c in ("x", "y", "z", "length", "width", "height")], axis=1
        )
        result: np.ndarray = stacked[rows]
        return result

    gt_box, dt_box = box(gt, gt_rows), box(pred, ranked)
    gt_q, dt_q = table_quaternions(gt)[gt_rows], table_quaternions(pred)[ranked]
    nearest, dist, first = _assign_kernel(
        np.where(evaluated, dt_group[ranked], -1),
        np.ascontiguousarray(dt_box[:, :3]),
        gt_offsets,
        np.ascontiguousarray(gt_box[:, :3]),
        len(gt_rows),
    )
    tp = {t: first & (dist < t) for t in AV2_THRESHOLDS_M}
    dt_score = pred.col("score").astype(np.float64)[ranked]
    dt_label = np.where(dt_group[ranked] >= 0, dt_group[ranked] % n_cls, -1)
    gt_label = gt_group[gt_rows] % n_cls if len(gt_rows) else np.zeros(0, np.int64)
    frame_pos = np.argsort(frame_order)[ranked]
    normalisation = np.array([AV2_TP_THRESHOLD_M, 1.0, np.pi])
    metrics: dict[str, dict[str, float]] = {}
    for c, name in enumerate(classes):
        num_gts = int((gt_label == c).sum())
        if num_gts == 0:
            metrics[name] = {"AP": 0.0, "ATE": AV2_TP_THRESHOLD_M, "ASE": 1.0, "AOE": np.pi, "CDS": 0.0}
            continue
        sel = np.flatnonzero(evaluated & (dt_label == c))
        # Stable sort by score over the (log, timestamp, category)-sorted frame.
        sel = sel[np.argsort(frame_pos[sel], kind="stable")]
        sel = sel[np.argsort(-dt_score[sel], kind="stable")]
        ap = float(np.mean([_average_precision(tp[t][sel], num_gts) for t in AV2_THRESHOLDS_M]))
        tp_rows = sel[tp[AV2_TP_THRESHOLD_M][sel]]
        errors = normalisation.copy()
        if len(tp_rows):
            g = nearest[tp_rows]
            errors = _tp_errors(
                dt_box[tp_rows, :3], gt_box[g, :3], dt_box[tp_rows, 3:], gt_box[g, 3:], dt_q[tp_rows], gt_q[g]
            )
        cds = ap * float(np.mean(1 - errors / normalisation))
        metrics[name] = {
            "AP": ap,
            "ATE": float(errors[0]),
            "ASE": float(errors[1]),
            "AOE": float(errors[2]),
            "CDS": cds,
        }
    keys = ("AP", "ATE", "ASE", "AOE", "CDS")
    metrics["AVERAGE_METRICS"] = {k: float(np.mean([metrics[c][k] for c in classes])) for k in keys}
    # pandas rounds with numpy (round half to even on the scaled value); so do we.
    return {name: {k: float(np.round(v, NUM_DECIMALS)) for k, v in row.items()} for name, row in metrics.items()}

"""Runs the official nuscenes-devkit 1.2.0 on our tables, building its boxes directly (no database).

The devkit's own ``add_center_dist``-equivalent (ego translation per box), ``filter_eval_boxes``
(with a stub ``nusc`` that answers the bike-rack lookups) and ``DetectionEval.evaluate`` run
unchanged. For the 18-class LT3D config the devkit's class list is patched, which is exactly what
the LT3D fork changes (``detection/constants.py``).
"""

from __future__ import annotations

import contextlib
import os

import numpy as np
import pytest

from lt3d.tables.table import table_quaternions
from lt3d.eval.config import EvalConfig


def import_devkit():
    if os.environ.get("LT3D_NO_SKIP") == "1":
        import nuscenes.eval.detection.evaluate  # noqa: F401  (fail loudly in CI)
    return pytest.importorskip("nuscenes.eval.detection.evaluate", reason="nuscenes-devkit is not installed")


class _StubNusc:
    """Just enough of ``NuScenes`` for ``filter_eval_boxes``' bike-rack lookup."""

    def __init__(self, racks_by_sample: dict[str, list[dict]]):
        self._samples = {t: {"anns": [f"{t}/{i}" for i in range(len(r))]} for t, r in racks_by_sample.items()}
        self._anns = {f"{t}/{i}": rec for t, r in racks_by_sample.items() for i, rec in enumerate(r)}

    def get(self, table: str, token: str) -> dict:
        if table == "sample":
            return self._samples.get(token, {"anns": []})
        return self._anns[token]


@contextlib.contextmanager
def devkit_classes(names: tuple[str, ...]):
    from nuscenes.eval.detection import data_classes

    saved = data_classes.DETECTION_NAMES
    data_classes.DETECTION_NAMES = list(names)
    try:
        yield
    finally:
        data_classes.DETECTION_NAMES = saved


def _eval_boxes(table, ego_xyz_by_sample, sample_tokens, is_gt):
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.detection.data_classes import DetectionBox

    quat = table_quaternions(table)
    tokens = [str(t) for t in table.col("sample_token")]
    xyz = np.stack([table.col(c).astype(np.float64) for c in "xyz"], 1)
    wlh = np.stack([table.col(c).astype(np.float64) for c in ("width", "length", "height")], 1)
    vel = np.stack([table.col("vx").astype(np.float64), table.col("vy").astype(np.float64)], 1)
    labels = [str(v) for v in table.col("label")]
    scores = table.col("score").astype(np.float64) if table.has("score") else np.full(len(table), -1.0)
    attrs = table.col("attribute") if table.has("attribute") else np.full(len(table), None)
    if is_gt and table.has("num_lidar_pts"):
        pts = table.col("num_lidar_pts").astype(int) + table.col("num_radar_pts").astype(int)
    else:
        pts = np.full(len(table), -1)
    boxes = EvalBoxes()
    per_sample: dict[str, list] = {t: [] for t in sample_tokens}
    for i in range(len(table)):
        ego = ego_xyz_by_sample[tokens[i]]
        per_sample[tokens[i]].append(DetectionBox(
            sample_token=tokens[i], translation=tuple(xyz[i].tolist()), size=tuple(wlh[i].tolist()),
            rotation=tuple(quat[i].tolist()), velocity=tuple(vel[i].tolist()),
            ego_translation=tuple((xyz[i] - ego).tolist()), num_pts=int(pts[i]),
            detection_name=labels[i], detection_score=float(scores[i]) if not is_gt else -1.0,
            attribute_name=attrs[i] or ""))
    for token, bs in per_sample.items():
        boxes.add_boxes(token, bs)
    return boxes


def run_devkit(gt, pred, frames, racks, cfg: EvalConfig):
    """Devkit metrics (``DetectionMetrics.serialize()``) for our tables under ``cfg``."""
    from nuscenes.eval.common.loaders import filter_eval_boxes
    from nuscenes.eval.detection.data_classes import DetectionConfig
    from nuscenes.eval.detection.evaluate import DetectionEval

    sample_tokens = list(pred.sample_list())
    ego = dict(zip([str(t) for t in frames.col("sample_token")],
                   np.stack([frames.col(c).astype(np.float64) for c in ("ego_x", "ego_y", "ego_z")], 1)))
    racks_by_sample: dict[str, list[dict]] = {}
    if racks is not None:
        rq = table_quaternions(racks)
        for i, t in enumerate(str(v) for v in racks.col("sample_token")):
            racks_by_sample.setdefault(t, []).append({
                "category_name": "static_object.bicycle_rack",
                "translation": [float(racks.col(c)[i]) for c in "xyz"],
                "size": [float(racks.col(c)[i]) for c in ("width", "length", "height")],
                "rotation": rq[i].tolist()})
    with devkit_classes(cfg.class_names):
        dk_cfg = DetectionConfig(class_range=dict(cfg.class_range_m), dist_fcn="center_distance",
                                 dist_ths=list(cfg.dist_ths_m), dist_th_tp=cfg.dist_th_tp_m,
                                 min_recall=cfg.min_recall, min_precision=cfg.min_precision,
                                 max_boxes_per_sample=500, mean_ap_weight=int(cfg.mean_ap_weight))
        gt_boxes = _eval_boxes(gt, ego, sample_tokens, True)
        pred_boxes = _eval_boxes(pred, ego, sample_tokens, False)
        nusc = _StubNusc(racks_by_sample)
        ev = DetectionEval.__new__(DetectionEval)
        ev.cfg, ev.verbose = dk_cfg, False
        ev.pred_boxes = filter_eval_boxes(nusc, pred_boxes, dk_cfg.class_range)
        ev.gt_boxes = filter_eval_boxes(nusc, gt_boxes, dk_cfg.class_range)
        ev.sample_tokens = ev.gt_boxes.sample_tokens
        metrics, md_list = ev.evaluate()
        return metrics.serialize(), md_list

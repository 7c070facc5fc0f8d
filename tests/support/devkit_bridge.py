"""Runs the official nuscenes-devkit 1.2.0 on our tables, building its boxes directly (no database).

The devkit's own ``add_center_dist``-equivalent (ego translation per box), ``filter_eval_boxes``
(with a stub ``nusc`` that answers the bike-rack lookups) and ``DetectionEval.evaluate`` run
unchanged. For the 18-class LT3D config the devkit's class list is patched, which is exactly what
the LT3D fork changes (``detection/constants.py``).
"""

from __future__ import annotations

import contextlib

import numpy as np

from lt3d.eval.config import EvalConfig
from lt3d.tables.table import table_quaternions


def import_devkit():
    from helpers import require_reference

    return require_reference("nuscenes.eval.detection.evaluate", "nuscenes-devkit")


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
        per_sample[tokens[i]].append(
            DetectionBox(
                sample_token=tokens[i],
                translation=tuple(xyz[i].tolist()),
                size=tuple(wlh[i].tolist()),
                rotation=tuple(quat[i].tolist()),
                velocity=tuple(vel[i].tolist()),
                ego_translation=tuple((xyz[i] - ego).tolist()),
                num_pts=int(pts[i]),
                detection_name=labels[i],
                detection_score=float(scores[i]) if not is_gt else -1.0,
                attribute_name=attrs[i] or "",
            )
        )
    for token, bs in per_sample.items():
        boxes.add_boxes(token, bs)
    return boxes


# The LT3D protocol transcribed from ../shared/docs/protocol.md §1-§2 (not from lt3d's configs, so
# that a wrong value in ours fails the parity tests instead of being copied into the oracle).
LT3D_CLASSES = (
    "car",
    "truck",
    "trailer",
    "bus",
    "construction_vehicle",
    "bicycle",
    "motorcycle",
    "emergency_vehicle",
    "adult",
    "child",
    "police_officer",
    "construction_worker",
    "stroller",
    "personal_mobility",
    "pushable_pullable",
    "debris",
    "traffic_cone",
    "barrier",
)
LT3D_CLASS_RANGE_M = {
    **{c: 50.0 for c in ("car", "truck", "bus", "trailer", "construction_vehicle", "emergency_vehicle")},
    **{
        c: 40.0
        for c in (
            "adult",
            "child",
            "police_officer",
            "construction_worker",
            "stroller",
            "personal_mobility",
            "pushable_pullable",
            "motorcycle",
            "bicycle",
        )
    },
    **{c: 30.0 for c in ("barrier", "traffic_cone", "debris")},
}
LT3D_PROTOCOL = {
    "dist_fcn": "center_distance",
    "dist_ths": [0.5, 1.0, 2.0, 4.0],
    "dist_th_tp": 2.0,
    "min_recall": 0.0,
    "min_precision": 0.0,
    "max_boxes_per_sample": 500,
    "mean_ap_weight": 5,
}


def devkit_config(protocol: str):
    """The devkit's ``DetectionConfig`` for ``protocol``, built without lt3d's configs.

    ``nuscenes``: the devkit's own ``config_factory('detection_cvpr_2019')``. ``nuscenes-lt3d``: the
    values of protocol.md (the LT3D fork changes only the class list and the clipping).
    """
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.data_classes import DetectionConfig

    if protocol == "nuscenes":
        return config_factory("detection_cvpr_2019")
    if protocol == "nuscenes-lt3d":
        return DetectionConfig(class_range=dict(LT3D_CLASS_RANGE_M), **LT3D_PROTOCOL)
    raise ValueError(f"no independent devkit config for protocol {protocol!r}")


def devkit_evaluator(gt, pred, frames, racks, cfg: EvalConfig, timings: dict | None = None):
    """A ready ``DetectionEval`` (boxes built, ``filter_eval_boxes`` applied) for our tables under the
    protocol ``cfg.name``, with the devkit class list patched for LT3D (keep the patch active
    while evaluating: use :func:`run_devkit`). ``timings`` receives the seconds of each part.

    Only the protocol's name is taken from ``cfg``; the devkit's thresholds, ranges and clipping come
    from :func:`devkit_config`.
    """
    import time

    from nuscenes.eval.common.loaders import filter_eval_boxes
    from nuscenes.eval.detection.evaluate import DetectionEval

    timings = {} if timings is None else timings
    t0 = time.perf_counter()
    sample_tokens = list(pred.sample_list())
    ego = dict(
        zip(
            [str(t) for t in frames.col("sample_token")],
            np.stack([frames.col(c).astype(np.float64) for c in ("ego_x", "ego_y", "ego_z")], 1),
        )
    )
    racks_by_sample: dict[str, list[dict]] = {}
    if racks is not None:
        rq = table_quaternions(racks)
        for i, t in enumerate(str(v) for v in racks.col("sample_token")):
            racks_by_sample.setdefault(t, []).append(
                {
                    "category_name": "static_object.bicycle_rack",
                    "translation": [float(racks.col(c)[i]) for c in "xyz"],
                    "size": [float(racks.col(c)[i]) for c in ("width", "length", "height")],
                    "rotation": rq[i].tolist(),
                }
            )
    dk_cfg = devkit_config(cfg.name)
    gt_boxes = _eval_boxes(gt, ego, sample_tokens, True)
    pred_boxes = _eval_boxes(pred, ego, sample_tokens, False)
    timings["build DetectionBox objects"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    nusc = _StubNusc(racks_by_sample)
    ev = DetectionEval.__new__(DetectionEval)
    ev.cfg, ev.verbose = dk_cfg, False
    ev.pred_boxes = filter_eval_boxes(nusc, pred_boxes, dk_cfg.class_range)
    ev.gt_boxes = filter_eval_boxes(nusc, gt_boxes, dk_cfg.class_range)
    ev.sample_tokens = ev.gt_boxes.sample_tokens
    timings["filter_eval_boxes"] = time.perf_counter() - t0
    return ev


def run_devkit(gt, pred, frames, racks, cfg: EvalConfig, timings: dict | None = None):
    """Devkit metrics (``DetectionMetrics.serialize()``) and metric data for our tables under the
    protocol ``cfg.name`` (see :func:`devkit_evaluator`).
    """
    import time

    timings = {} if timings is None else timings
    names = LT3D_CLASSES if cfg.name == "nuscenes-lt3d" else None
    with devkit_classes(names) if names else contextlib.nullcontext():
        ev = devkit_evaluator(gt, pred, frames, racks, cfg, timings)
        t0 = time.perf_counter()
        metrics, md_list = ev.evaluate()
        timings["DetectionEval.evaluate"] = time.perf_counter() - t0
        return metrics.serialize(), md_list

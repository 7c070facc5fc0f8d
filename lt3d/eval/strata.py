"""AP per stratum of the ground truth: sparse / dense objects by in-box LiDAR points, and
distance bins, under two rules.

* **restrict** (the distance bins' rule so far, ``lt3d.eval.inputs.restrict_to_range_bin``): GT and
  predictions are both cut to the bin by their ego distance. It needs the stratifying value on
  both sides, so it applies to distance bins only (a prediction has no point count).
* **ignore** (as the IJCV late-fusion release scores its strata): the stratum's GT are the
  positives; every prediction is matched greedily to them as usual, and a prediction that is not
  a true positive but lies within the threshold of a GT of its class from **another** stratum is
  neither TP nor FP (removed from the ranking); any other prediction is a false positive. So a
  correct detection of a dense object does not count against the sparse stratum.

Lidar-point strata split each class at the median ``num_lidar_pts`` of its evaluated GT boxes:
sparse ``<=`` median, dense ``>`` median (the release's rule). LCA 0, the protocol's thresholds and
AP; no TP errors.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lt3d.errors import LT3DError
from lt3d.eval.accumulate import accumulate_curve, calc_ap, calc_ap_av2_hierarchy
from lt3d.eval.config import EvalConfig
from lt3d.eval.group_means import class_group_means
from lt3d.eval.inputs import EvalInputs, gt_in_taxonomy
from lt3d.eval.matching import greedy_match, nearest_other_class
from lt3d.tables.table import Table

STRATA_KINDS = ("lidar-points",)
RULES = ("restrict", "ignore")


def check_strata_options(strata: str | None, rule: str | None) -> None:
    """Refuse bad strata options before any work (library names: ``strata``, ``strata_rule``).
    ``rule`` None: each kind's own (restrict for distance bins, ignore for lidar points).
    """
    if strata is not None and strata not in STRATA_KINDS:
        raise LT3DError(f"strata: expected one of {', '.join(STRATA_KINDS)}, got {strata!r}")
    if rule is not None and rule not in RULES:
        raise LT3DError(f"strata_rule: expected one of {', '.join(RULES)}, got {rule!r}")
    if strata == "lidar-points" and rule == "restrict":
        raise LT3DError(
            "strata_rule='restrict' cuts predictions by the stratifying value, and a prediction has "
            "no LiDAR point count: lidar-points strata are scored with strata_rule='ignore'"
        )


def stratum_class_aps(inputs: EvalInputs, cfg: EvalConfig, selected: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((C,) AP at LCA 0, mean over the thresholds, (C,) GT count) of the stratum whose GT rows
    are ``selected`` (bool over ``inputs.gt``), under the ignore rule.
    """
    n_cls, n_samples = len(cfg.class_names), len(inputs.sample_tokens)
    th = np.asarray(cfg.dist_ths_m, dtype=np.float64)
    use_z = cfg.distance == "3d"
    pred = inputs.pred
    positives, others = inputs.gt.subset(selected), inputs.gt.subset(~selected)
    match, _ = greedy_match(pred, positives, n_samples, np.eye(n_cls, dtype=bool), th, use_z)
    # column 1 with this "LCA": the nearest GT of the prediction's own class among the others
    near = nearest_other_class(pred, others, n_samples, np.eye(n_cls, dtype=np.int64), use_z)[:, 1]
    npos = np.bincount(positives.label, minlength=n_cls)
    bounds = np.r_[0, np.cumsum(np.bincount(pred.label, minlength=n_cls))]
    ap = np.zeros((n_cls, len(th)))
    for c in range(n_cls):
        block = slice(bounds[c], bounds[c + 1])
        for t, threshold in enumerate(th):
            is_tp = match[t, block] >= 0
            kept = is_tp | ~(near[block] < threshold)
            if cfg.ap_interp == "av2-hierarchy":
                ap[c, t] = calc_ap_av2_hierarchy(is_tp[kept], int(npos[c]))
            else:
                md = accumulate_curve(is_tp[kept], pred.score[block][kept], int(npos[c]))
                ap[c, t] = calc_ap(md, cfg.min_recall, cfg.min_precision)
    return ap.mean(axis=1), npos


def _stratum_block(class_ap: np.ndarray, npos: np.ndarray, cfg: EvalConfig) -> dict[str, Any]:
    return {
        "classes": {c: float(class_ap[i]) for i, c in enumerate(cfg.class_names)},
        "groups": class_group_means(class_ap, npos, cfg),
        "num_gt": {c: int(npos[i]) for i, c in enumerate(cfg.class_names)},
    }


def lidar_point_strata(gt: Table, inputs: EvalInputs, cfg: EvalConfig) -> dict[str, Any]:
    """The ``lt3d["strata"]["lidar-points"]`` block: each class split at its median in-box LiDAR
    point count, sparse and dense scored under the ignore rule.
    """
    table = gt_in_taxonomy(gt, cfg)  # the table whose rows inputs.gt.row counts
    if not table.has("num_lidar_pts"):
        raise LT3DError("lidar-points strata need the GT's num_lidar_pts column (written by `lt3d-fuse gt`)")
    points = np.asarray(table.col("num_lidar_pts"), dtype=np.float64)[inputs.gt.row]
    label = inputs.gt.label
    median = np.full(len(cfg.class_names), np.nan)
    for c in range(len(cfg.class_names)):
        if (label == c).any():
            median[c] = float(np.median(points[label == c]))
    sparse = points <= median[label]
    strata = {}
    for name, selected in (("sparse", sparse), ("dense", ~sparse)):
        strata[name] = _stratum_block(*stratum_class_aps(inputs, cfg, selected), cfg)
    return {
        "rule": "ignore",
        "split": "each class at the median num_lidar_pts of its evaluated GT: sparse <= median",
        "median_points": {c: (None if np.isnan(m) else float(m)) for c, m in zip(cfg.class_names, median)},
        "strata": strata,
    }


def distance_strata_ignore(
    inputs: EvalInputs, cfg: EvalConfig, edges_m: tuple[float, ...]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(per_range, per_range_mean_ap) of the distance bins under the ignore rule: a bin's GT are
    those whose ego distance lies in [lo, hi); predictions are not cut.
    """
    per_range, per_range_map = {}, {}
    for lo, hi in zip(edges_m[:-1], edges_m[1:]):
        selected = (inputs.gt.ego_dist >= lo) & (inputs.gt.ego_dist < hi)
        class_ap, _ = stratum_class_aps(inputs, cfg, selected)
        name = f"{lo:g}-{hi:g}"
        per_range[name] = {c: float(class_ap[i]) for i, c in enumerate(cfg.class_names)}
        per_range_map[name] = float(class_ap.mean())
    return per_range, per_range_map

"""Per-class AP at every threshold and LCA level, TP errors, confusion matrices.

Input: ``EvalInputs`` (filtered arrays). Output: plain dicts/arrays that ``summary`` turns into
the report. The greedy match is run once per threshold for all classes; hierarchical levels reuse
it, because own-class matching (and hence every TP and every ``taken`` flag) is the same at every
level — a level only turns some FPs into ignored predictions (protocol §3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lt3d.eval.accumulate import (
    MetricData,
    accumulate_curve,
    angle_diff,
    calc_ap,
    calc_ap_av2_hierarchy,
    calc_tp,
    scale_iou,
)
from lt3d.eval.config import TP_METRICS, EvalConfig
from lt3d.eval.inputs import EvalBoxes, EvalInputs
from lt3d.eval.matching import greedy_match, nearest_other_class

CONFUSION_THRESHOLD_M = 2.0


@dataclass(frozen=True)
class ClassMetrics:
    """Everything computed for the classes of one protocol.

    Attributes:
        ap: (L, C, T) AP per LCA level (in ``cfg.lca_levels`` order), class and threshold.
        tp_errors: class -> TP metric -> error (NaN where the protocol says so).
        curves: (class, threshold) -> LCA0 ``MetricData``.
        hier_precision: (level, class, threshold) -> 101-point precision for LCA >= 1.
        npos: (C,) GT count per class after filtering.
        npred: (C,) prediction count per class after filtering.
    """

    ap: np.ndarray
    tp_errors: dict[str, dict[str, float]]
    curves: dict[tuple[str, float], MetricData]
    hier_precision: dict[tuple[int, str, float], np.ndarray]
    npos: np.ndarray
    npred: np.ndarray


def _tp_error_arrays(
    gt: EvalBoxes,
    pred: EvalBoxes,
    pred_idx: np.ndarray,
    gt_idx: np.ndarray,
    dist: np.ndarray,
    class_name: str,
    cfg: EvalConfig,
) -> dict[str, np.ndarray]:
    """TP errors of matched pairs (rows of ``pred`` and ``gt``), in ranked order."""
    period = np.pi if class_name in cfg.orient_period_pi else 2 * np.pi
    gt_attr = gt.attr[gt_idx]
    attr_acc = np.where(gt_attr == 0, np.nan, (gt_attr == pred.attr[pred_idx]).astype(np.float64))
    dv = gt.vel[gt_idx] - pred.vel[pred_idx]
    return {
        "trans_err": dist,
        "vel_err": np.sqrt(dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1]),
        "scale_err": 1 - scale_iou(gt.lwh[gt_idx], pred.lwh[pred_idx]),
        "orient_err": np.abs(angle_diff(gt.yaw[gt_idx], pred.yaw[pred_idx], period)),
        "attr_err": 1 - attr_acc,
    }


@dataclass(frozen=True)
class MatchedPredictions:
    """The greedy match of every prediction, once, for all that is computed from it.

    Attributes:
        thresholds: the matching thresholds, metres: the protocol's, then ``dist_th_tp_m`` when
            TP errors are wanted and it is not one of them.
        match: (T, P) GT row matched at each threshold, -1 for a false positive.
        dist: (T, P) distance to that GT, metres (inf for none).
        other: (P, 3) distance to the nearest GT of another class at LCA <= level (column 1
            siblings, 2 any), None when no hierarchical level is computed.
        levels: the LCA levels computed.
        tp_col: the row of ``match`` at ``dist_th_tp_m``, -1 without TP errors.
    """

    thresholds: tuple[float, ...]
    match: np.ndarray
    dist: np.ndarray
    other: np.ndarray | None
    levels: tuple[int, ...]
    tp_col: int

    def ignored(self, rows: slice | np.ndarray, t: int, level: int) -> np.ndarray:
        """Of the predictions ``rows``, the false positives at threshold row ``t`` that ``level``
        ignores (an other-class GT at LCA <= level lies within the threshold).
        """
        if level == 0:
            return np.zeros(len(self.match[t, rows]), dtype=bool)
        if self.other is None:
            raise ValueError("MatchedPredictions.other is computed when an LCA level above 0 is evaluated")
        return (self.match[t, rows] < 0) & (self.other[rows, level] < self.thresholds[t])


def match_predictions(
    inputs: EvalInputs, cfg: EvalConfig, levels: tuple[int, ...] | None = None, with_tp: bool = True
) -> MatchedPredictions:
    """Greedy-match the predictions (already in ranking order) at every threshold, and find each
    one's nearest other-class GT when a hierarchical level is asked for.
    """
    levels = tuple(cfg.lca_levels if levels is None else levels)
    thresholds = list(cfg.dist_ths_m)
    if with_tp and cfg.dist_th_tp_m not in thresholds:
        thresholds.append(cfg.dist_th_tp_m)
    th = np.asarray(thresholds, dtype=np.float64)
    use_z = cfg.distance == "3d"
    n_samples = len(inputs.sample_tokens)
    n_cls = len(cfg.class_names)
    match, dist = greedy_match(inputs.pred, inputs.gt, n_samples, np.eye(n_cls, dtype=bool), th, use_z)
    other = (
        nearest_other_class(inputs.pred, inputs.gt, n_samples, cfg.taxonomy.lca_matrix, use_z)
        if max(levels) > 0
        else None
    )
    tp_col = thresholds.index(cfg.dist_th_tp_m) if with_tp else -1
    return MatchedPredictions(tuple(float(t) for t in thresholds), match, dist, other, levels, tp_col)


def tp_error_arrays(
    inputs: EvalInputs, matched: MatchedPredictions, rows: np.ndarray, class_name: str, cfg: EvalConfig, t: int
) -> dict[str, np.ndarray]:
    """TP errors of the prediction rows ``rows`` (true positives at threshold row ``t`` of the
    match), in their order, against the GT each matched there.
    """
    return _tp_error_arrays(
        inputs.gt, inputs.pred, rows, matched.match[t, rows], matched.dist[t, rows], class_name, cfg
    )


def compute_class_metrics(
    inputs: EvalInputs,
    cfg: EvalConfig,
    levels: tuple[int, ...] | None = None,
    with_tp: bool = True,
    matched: MatchedPredictions | None = None,
) -> ClassMetrics:
    """AP for every class x threshold x LCA level, plus TP errors at ``cfg.dist_th_tp_m``
    (``matched``: a match already made with the same levels and ``with_tp``).
    """
    matched = matched or match_predictions(inputs, cfg, levels, with_tp)
    levels, with_tp = matched.levels, matched.tp_col >= 0
    classes = cfg.class_names
    n_cls = len(classes)
    thresholds = list(matched.thresholds)
    pred = inputs.pred  # in ranking order
    match = matched.match
    npos = np.bincount(inputs.gt.label, minlength=n_cls)
    npred = np.bincount(pred.label, minlength=n_cls)
    bounds = np.r_[0, np.cumsum(npred)]
    ap = np.zeros((len(levels), n_cls, len(cfg.dist_ths_m)))
    curves: dict[tuple[str, float], MetricData] = {}
    hier_precision: dict[tuple[int, str, float], np.ndarray] = {}
    tp_errors: dict[str, dict[str, float]] = {}
    tp_col = matched.tp_col
    for c, name in enumerate(classes):
        block = slice(bounds[c], bounds[c + 1])
        scores = pred.score[block]
        for t, threshold in enumerate(thresholds):
            is_tp = match[t, block] >= 0
            errors = None
            if with_tp:
                tp_rows = np.flatnonzero(is_tp) + bounds[c]
                errors = tp_error_arrays(inputs, matched, tp_rows, name, cfg, t)
            md = accumulate_curve(is_tp, scores, int(npos[c]), errors)
            if t == tp_col:
                tp_errors[name] = {
                    m: (np.nan if m in cfg.tp_nan.get(name, ()) else calc_tp(md, cfg.min_recall, m)) for m in TP_METRICS
                }
            if t >= len(cfg.dist_ths_m):
                continue
            curves[(name, threshold)] = md
            for li, level in enumerate(levels):
                if level == 0:
                    kept_tp, kept_scores = is_tp, scores
                else:
                    ignored = matched.ignored(block, t, level)
                    kept_tp, kept_scores = is_tp[~ignored], scores[~ignored]
                if cfg.ap_interp == "av2-hierarchy":
                    ap[li, c, t] = calc_ap_av2_hierarchy(kept_tp, int(npos[c]))
                    continue
                level_md = md if level == 0 else accumulate_curve(kept_tp, kept_scores, int(npos[c]))
                ap[li, c, t] = calc_ap(level_md, cfg.min_recall, cfg.min_precision)
                if level > 0:
                    hier_precision[(level, name, threshold)] = level_md.precision
    return ClassMetrics(
        ap=ap, tp_errors=tp_errors, curves=curves, hier_precision=hier_precision, npos=npos, npred=npred
    )


def confusion_matrices(inputs: EvalInputs, cfg: EvalConfig) -> dict[str, dict[str, Any]]:
    """Per coarse class: (K,K) fraction of class-i predictions matched (greedy, 2 m) to class-j GT.

    Each row is an independent greedy matching of that class's predictions against the GT of
    every class of the superclass; unmatched predictions are ignored. A row with no match is NaN.
    """
    tax = cfg.taxonomy
    n_cls = len(tax.classes)
    parent = np.array([tax.coarse_classes.index(tax.parent[c]) for c in tax.classes])
    allowed = parent[:, None] == parent[None, :]
    pred = inputs.pred  # in ranking order: each class's predictions by descending score
    match, _ = greedy_match(
        pred,
        inputs.gt,
        len(inputs.sample_tokens),
        allowed,
        np.array([CONFUSION_THRESHOLD_M]),
        cfg.distance == "3d",
        group=pred.label,
    )
    matched = match[0] >= 0
    counts = np.zeros((n_cls, n_cls))
    np.add.at(counts, (pred.label[matched], inputs.gt.label[match[0][matched]]), 1)
    out = {}
    for coarse in tax.coarse_classes:
        members = [tax.index(c) for c in tax.members(coarse)]
        block = counts[np.ix_(members, members)]
        totals = block.sum(axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(totals > 0, block / np.where(totals == 0, 1, totals), np.nan)
        out[coarse] = {
            "classes": [tax.classes[i] for i in members],
            "matrix": frac.tolist(),
            "matched": block.sum(axis=1).astype(int).tolist(),
            "counts": block.astype(int).tolist(),
        }
    return out

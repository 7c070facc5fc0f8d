"""How well scores are calibrated: expected calibration error (ECE) and reliability curves.

A detection score is calibrated when, among detections of score about s, a share s are true
positives. Here a detection is a true positive when the greedy match at ``cfg.dist_th_tp_m`` (2 m
in the nuScenes protocols; LCA 0) gives it a GT. Scores are put in ``N_BINS`` equal bins of [0, 1]
(a score above 1 counts in the last bin, below 0 in the first); per bin, confidence is the mean
score and accuracy the share of true positives; ECE = sum over bins of (bin size / N) x
|accuracy - confidence|. Per class, and per group with the group's detections pooled. ECE depends
on the detections' count of false positives as much as on their ranking: it says whether the
scores can be read as probabilities (what calibrated late fusion claims), not how good the
ranking is (AP says that).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lt3d.eval.config import EvalConfig
from lt3d.eval.inputs import EvalInputs
from lt3d.eval.metrics import MatchedPredictions

N_BINS = 10


def reliability(score: np.ndarray, is_tp: np.ndarray, n_bins: int = N_BINS) -> dict[str, Any]:
    """{"ece", "num_pred", "confidence", "accuracy", "count"} of one set of detections (bins
    without detections: NaN confidence and accuracy, count 0); ECE NaN without detections.
    """
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    which = np.clip(np.searchsorted(edges, score, side="right") - 1, 0, n_bins - 1)
    count = np.bincount(which, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        confidence = np.bincount(which, weights=score, minlength=n_bins) / count
        accuracy = np.bincount(which, weights=is_tp.astype(np.float64), minlength=n_bins) / count
    n = int(count.sum())
    ece = float(np.nansum(count / max(n, 1) * np.abs(accuracy - confidence))) if n else float("nan")
    return {
        "ece": ece,
        "num_pred": n,
        "confidence": confidence.tolist(),
        "accuracy": accuracy.tolist(),
        "count": count.astype(int).tolist(),
    }


def calibration_block(inputs: EvalInputs, cfg: EvalConfig, matched: MatchedPredictions) -> dict[str, Any]:
    """The ``lt3d["calibration"]`` block: per class ECE, per group ECE and reliability curve."""
    t = (
        matched.thresholds.index(float(cfg.dist_th_tp_m))
        if float(cfg.dist_th_tp_m) in matched.thresholds
        else len(cfg.dist_ths_m) - 1
    )
    is_tp = matched.match[t] >= 0
    score, label = inputs.pred.score, inputs.pred.label
    classes = {}
    for c, name in enumerate(cfg.class_names):
        mine = label == c
        r = reliability(score[mine], is_tp[mine])
        classes[name] = {"ece": r["ece"], "num_pred": r["num_pred"]}
    groups = {}
    for group, members in [*cfg.taxonomy.groups.items(), ("All", cfg.class_names)]:
        mine = np.isin(label, [cfg.taxonomy.index(c) for c in members])
        groups[group] = reliability(score[mine], is_tp[mine])
    return {"threshold_m": float(matched.thresholds[t]), "bins": N_BINS, "classes": classes, "groups": groups}

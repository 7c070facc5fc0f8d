"""From a ranked list of TP/FP flags to 101-point curves, AP and TP errors (the devkit's algebra).

``accumulate_curve`` reproduces ``nuscenes.eval.detection.algo.accumulate`` after its matching
loop, ``calc_ap`` and ``calc_tp`` the functions of the same name, all to floating-point identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lt3d.eval.config import TP_METRICS

N_RECALL_POINTS = 101


@dataclass(frozen=True)
class MetricData:
    """101-point curves of one (class, threshold): the devkit's ``DetectionMetricData``."""

    recall: np.ndarray
    precision: np.ndarray
    confidence: np.ndarray
    trans_err: np.ndarray
    vel_err: np.ndarray
    scale_err: np.ndarray
    orient_err: np.ndarray
    attr_err: np.ndarray

    @classmethod
    def no_predictions(cls) -> MetricData:
        """Zero precision and confidence, unit errors: what the devkit returns for no GT or no TP."""
        ones = np.ones(N_RECALL_POINTS)
        zeros = np.zeros(N_RECALL_POINTS)
        return cls(np.linspace(0, 1, N_RECALL_POINTS), zeros, zeros, ones, ones, ones, ones, ones)

    @property
    def max_recall_ind(self) -> int:
        """Index of the last non-zero confidence (the highest recall reached), 0 if none."""
        non_zero = np.nonzero(self.confidence)[0]
        return int(non_zero[-1]) if len(non_zero) else 0

    def serialize(self) -> dict[str, list[float]]:
        return {k: getattr(self, k).tolist() for k in self.__dataclass_fields__}


def cummean(x: np.ndarray) -> np.ndarray:
    """Running mean ignoring NaN; all-NaN gives ones (the devkit's convention)."""
    if np.isnan(x).sum() == len(x):
        return np.ones(len(x))
    sum_vals = np.nancumsum(x.astype(float))
    count_vals = np.cumsum(~np.isnan(x))
    result: np.ndarray = np.divide(sum_vals, count_vals, out=np.zeros_like(sum_vals), where=count_vals != 0)
    return result


def pr_curve(is_tp: np.ndarray, scores: np.ndarray, npos: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw (precision, recall, confidence) at every ranked prediction."""
    tp = np.cumsum(is_tp).astype(float)
    fp = np.cumsum(~is_tp).astype(float)
    return tp / (fp + tp), tp / float(npos), scores


def accumulate_curve(
    is_tp: np.ndarray, scores: np.ndarray, npos: int, tp_errors: dict[str, np.ndarray] | None = None
) -> MetricData:
    """Interpolated curves for one class and threshold.

    Args:
        is_tp: (P,) bool, predictions in descending score order.
        scores: (P,) float64 their scores.
        npos: number of GT of the class.
        tp_errors: per TP metric, (n_TP,) errors of the true positives in ranked order.
    """
    if npos == 0 or not is_tp.any():
        return MetricData.no_predictions()
    prec, rec, conf = pr_curve(is_tp, scores, npos)
    rec_interp = np.linspace(0, 1, N_RECALL_POINTS)
    prec_i = np.interp(rec_interp, rec, prec, right=0)
    conf_i = np.interp(rec_interp, rec, conf, right=0)
    match_conf = scores[is_tp]
    curves = {}
    for key in TP_METRICS:
        errors = (tp_errors or {}).get(key)
        if errors is None:
            curves[key] = np.ones(N_RECALL_POINTS)
            continue
        tmp = cummean(np.asarray(errors, dtype=np.float64))
        curves[key] = np.interp(conf_i[::-1], match_conf[::-1], tmp[::-1])[::-1]
    return MetricData(recall=rec_interp, precision=prec_i, confidence=conf_i, **curves)


def calc_ap(md: MetricData, min_recall: float, min_precision: float) -> float:
    """Mean precision above ``min_recall`` (its bin excluded), less ``min_precision``, rescaled."""
    prec = np.copy(md.precision)
    prec = prec[round(100 * min_recall) + 1 :]
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_ap_av2_hierarchy(is_tp: np.ndarray, npos: int) -> float:
    """AV2 ``accumulate_hierarchy``'s AP: precision at 101 recall points including 0, no envelope."""
    if npos == 0 or not is_tp.any():
        return 0.0
    prec, rec, _ = pr_curve(is_tp, np.zeros(len(is_tp)), npos)
    return float(np.mean(np.interp(np.linspace(0, 1, N_RECALL_POINTS), rec, prec, right=0)))


def calc_tp(md: MetricData, min_recall: float, metric_name: str) -> float:
    """Mean error from just above ``min_recall`` to the highest recall reached; 1.0 if none."""
    first_ind = round(100 * min_recall) + 1
    last_ind = md.max_recall_ind
    if last_ind < first_ind:
        return 1.0
    return float(np.mean(getattr(md, metric_name)[first_ind : last_ind + 1]))


def angle_diff(x: np.ndarray, y: np.ndarray, period: np.ndarray | float) -> np.ndarray:
    """Smallest signed difference x - y for the given period(s), in (-pi, pi]."""
    diff = np.mod(x - y + period / 2, period) - period / 2
    result: np.ndarray = np.where(diff > np.pi, diff - 2 * np.pi, diff)
    return result


def scale_iou(lwh_a: np.ndarray, lwh_b: np.ndarray) -> np.ndarray:
    """Aligned 3D IoU of boxes of sizes (N,3) and (N,3) centred at one point."""
    inter = np.prod(np.minimum(lwh_a, lwh_b), axis=1)
    result: np.ndarray = inter / (np.prod(lwh_a, axis=1) + np.prod(lwh_b, axis=1) - inter)
    return result

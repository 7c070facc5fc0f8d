"""Fitting a late-fusion calibration on a held-out split (never the evaluated one).

``fit_platt`` is the alternative: per class and modality, a logistic map of the score's logit
fitted on the calibration split's TP/FP labels (LiDAR: greedy one-to-one within 2 m of a
same-class GT box, the evaluator's matching; 2D: COCO matching at IoU 0.5 against ``gt2d``), and
the prior p = that class's LiDAR TP rate.

``fit_coordinate`` is the follow-up's search (``main_tune.py``), run on a calibration split: per
class, starting from a value of ``c``, try ``c + step``; keep going up while the class's LCA 0 AP
(mean over the distance thresholds) improves; otherwise try ``c - step`` and keep going down; stop
at the first step that does not improve. The matches are computed once (they do not depend on
``c``); each trial re-fuses and evaluates that class alone, which is what makes it fast.

``fit_thresholds`` is the same search on the per-class LiDAR score thresholds of a rule that has
them (the IJCV release tuned ``final_lidar_threshold_map.json`` on the split it reports): each
trial re-matches, since a threshold changes which boxes compete for the 2D boxes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import cast

import numpy as np

from lt3d.errors import LT3DError
from lt3d.eval import evaluate, load_config
from lt3d.eval.config import EvalConfig
from lt3d.fusion.calibration import Calibration
from lt3d.fusion.latefusion import LateFusion
from lt3d.fusion.stage import Evidence
from lt3d.tables.gt_dir import GTDir, as_gt_dir
from lt3d.tables.provenance import samples_digest
from lt3d.tables.table import Table, column_codes, unique_strings


def class_ap(
    fused: Table, gt: Table, cls: str, cfg: EvalConfig, frames: Table | None, bike_racks: Table | None
) -> float:
    """LCA 0 AP of one class (mean over thresholds), evaluating that class's rows alone."""
    pred = fused.filter(column_codes(fused, "label", (cls,)) == 0)
    truth = gt.filter(column_codes(gt, "label", (cls,)) == 0)
    # Calibration is a setting chosen on a split the protocol allows to be the detector's
    # training split; the overlap guard is for reported figures (eval, eval2d).
    report = evaluate(truth, pred, cfg, frames=frames, bike_racks=bike_racks, allow_train_overlap=True)
    return float(report.summary["mean_dist_aps"][cls])


def coordinate_search(
    objective: Callable[[float], float],
    start: float,
    step: float,
    max_steps: int = 50,
    bounds: tuple[float, float] = (0.0, np.inf),
) -> float:
    """The follow-up's 1-D search: from ``start`` try ``+step`` repeatedly while the objective
    strictly improves; if the first upward step does not improve, go down instead (staying within
    ``bounds``, inclusive). Returns the last improving value (``start`` if none).
    """
    best_c, best = start, objective(start)
    for direction in (+1, -1):
        c, moved = best_c, False
        for _ in range(max_steps):
            trial = round(c + direction * step, 6)
            if not bounds[0] <= trial <= bounds[1]:
                break
            value = objective(trial)
            if value <= best:
                break
            best_c, best, c, moved = trial, value, trial, True
        if moved:
            break  # improving upward: the follow-up does not also try downward
    return best_c


MIN_PLATT_SAMPLES = 10


def logistic_fit(score: np.ndarray, is_tp: np.ndarray, l2: float = 1e-3) -> tuple[float, float] | None:
    """(slope, intercept) of P(TP | score) = sigmoid(slope * logit(score) + intercept), by
    maximum likelihood with a small L2 penalty; None with fewer than 10 labels or one class only.
    """
    from scipy.optimize import minimize

    from lt3d.fusion.calibration import logit

    y = np.asarray(is_tp, dtype=np.float64)
    if len(y) < MIN_PLATT_SAMPLES or y.min() == y.max():
        return None
    x = logit(score)

    def loss_grad(w: np.ndarray) -> tuple[float, np.ndarray]:
        z = w[0] * x + w[1]
        prob = 1.0 / (1.0 + np.exp(-z))
        loss = np.sum(np.logaddexp(0.0, z) - y * z) + l2 * float(w @ w)
        return float(loss), np.array([np.sum((prob - y) * x), np.sum(prob - y)]) + 2 * l2 * w

    res = minimize(loss_grad, np.array([1.0, 0.0]), jac=True, method="L-BFGS-B")
    return float(res.x[0]), float(res.x[1])


def lidar_tp_labels(
    lidar: Table, gt: Table, frames: Table | None, bike_racks: Table | None, cfg: EvalConfig, threshold_m: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """(rows, is_tp) of the LiDAR boxes the protocol evaluates (inside the class ranges): TP when
    greedily matched, by score, to a same-class GT box within ``threshold_m``.
    """
    from lt3d.eval.inputs import prepare_inputs
    from lt3d.eval.matching import greedy_match

    inputs = prepare_inputs(gt, lidar, cfg, frames, bike_racks)
    allowed = np.eye(len(cfg.class_names), dtype=bool)
    match, _ = greedy_match(
        inputs.pred, inputs.gt, len(inputs.sample_tokens), allowed, np.array([threshold_m]), cfg.distance == "3d"
    )
    return inputs.pred.row, match[0] >= 0


def boxes2d_tp_labels(boxes2d: Table, gt2d: Table, cameras: Table, classes: tuple[str, ...]) -> np.ndarray:
    """(N,) per 2D box: a TP at IoU 0.5 under COCO matching against ``gt2d``."""
    from lt3d.eval.image.inputs import prepare_image_inputs
    from lt3d.eval.image.matching import match_images

    inputs = prepare_image_inputs(gt2d, boxes2d, cameras, classes)
    result = match_images(inputs.pred, inputs.gt, len(inputs.images), len(classes))
    at_50 = int(np.argmin(np.abs(result.thresholds - 0.5)))
    matched: np.ndarray = result.matched[at_50].astype(bool)
    return matched


def require_something_to_fit(lidar: Table, gt: Table) -> None:
    """A calibration fitted on nothing would be the start calibration under a new name: refused."""
    if len(lidar) == 0:
        raise LT3DError("calibrate: the LiDAR table (lidar) has no rows: there is nothing to fit on")
    if len(gt) == 0:
        raise LT3DError("calibrate: the ground truth (gt) has no boxes: there is nothing to fit against")


def fit_platt(
    stage: LateFusion,
    lidar: Table,
    evidence: Evidence,
    gt: Table | GTDir,
    frames: Table | None = None,
    gt2d: Table | None = None,
    bike_racks: Table | None = None,
    start: Calibration | None = None,
    protocol: str = "nuscenes-lt3d",
) -> Calibration:
    """Per-class Platt coefficients for both modalities and the prior, fitted on this split.

    ``gt`` is the split's Boxes3D ground truth with its ``frames``, ``gt2d`` (the GT projected into
    the cameras) and ``bike_racks`` beside it, or a ``GTDir`` holding them. Only boxes the stage
    would use are fitted on (LiDAR score > ``min_lidar_score``, 2D score >= ``min_2d_score``). A
    class with too few labels keeps the start's ``c`` (2D) or the raw score (3D), and its start
    prior.
    """
    truth = as_gt_dir(gt, "fit_platt", frames=frames, gt2d=gt2d, bike_racks=bike_racks)
    gt = cast(Table, truth.gt)  # a Table, or what require_table names
    frames, gt2d, bike_racks = truth.frames, truth.gt2d, truth.bike_racks
    base = start or stage.active_calibration
    stage = replace(stage, calibration=base, allow_calibration_overlap=True)
    stage.check_inputs(lidar, evidence)
    require_something_to_fit(lidar, gt)
    if gt2d is None:
        raise LT3DError(
            "fit_platt needs the 2D ground truth (`gt2d`: gt2d.parquet in a GT_DIR, which lt3d-fuse gt "
            "writes when cameras are known)"
        )
    cfg = load_config(protocol)
    rows, is_tp = lidar_tp_labels(lidar, gt, frames, bike_racks, cfg)
    s3 = lidar.col("score").astype(np.float64)[rows]
    labels3 = lidar.col("label").astype(str)[rows]
    use3 = s3 > stage.min_lidar_score
    b2 = evidence.table("boxes2d")
    tp2 = boxes2d_tp_labels(b2, gt2d, evidence.table("cameras"), cfg.class_names)
    s2 = b2.col("score").astype(np.float64)
    labels2 = b2.col("label").astype(str)
    use2 = s2 >= stage.min_2d_score
    current = base
    for cls in cfg.class_names:
        if cls not in current.classes:
            continue
        m3 = use3 & (labels3 == cls)
        m2 = use2 & (labels2 == cls)
        platt_3d, platt_2d = logistic_fit(s3[m3], is_tp[m3]), logistic_fit(s2[m2], tp2[m2])
        prior = (
            float(np.clip(is_tp[m3].mean(), 0.01, 0.99)) if m3.sum() >= MIN_PLATT_SAMPLES else current.classes[cls].p
        )
        current = current.with_class(cls, platt_3d=platt_3d, platt_2d=platt_2d, p=prior)
    samples = tuple(lidar.sample_list())
    return replace(current, method="platt", samples=samples, samples_sha256=samples_digest(samples), source="")


def _search_setup(
    stage: LateFusion, calibration: Calibration, lidar: Table, evidence: Evidence, gt: Table, step: float, protocol: str
) -> tuple[LateFusion, EvalConfig]:
    """A coordinate search's checks and set-up: the stage with ``calibration`` (free to fuse the
    split it is fitted on) and the protocol's LCA 0 config.
    """
    if not 0 < step < float("inf"):
        raise LT3DError(f"calibrate: step must be a finite number > 0, got {step}")
    stage = replace(stage, calibration=calibration, allow_calibration_overlap=True)
    stage.check_inputs(lidar, evidence)
    require_something_to_fit(lidar, gt)
    return stage, replace(load_config(protocol), lca_levels=(0,), confusion=False)


def fit_coordinate(
    stage: LateFusion,
    lidar: Table,
    evidence: Evidence,
    gt: Table | GTDir,
    frames: Table | None = None,
    bike_racks: Table | None = None,
    start: Calibration | None = None,
    step: float = 0.1,
    max_steps: int = 50,
    protocol: str = "nuscenes-lt3d",
    progress: Callable[[str, float, float], None] | None = None,
) -> Calibration:
    """Per-class ``c`` by coordinate search on this (calibration) split; ``p`` kept from ``start``.

    Args:
        stage: the late-fusion stage whose thresholds the calibration is for.
        lidar: the calibration split's LiDAR table.
        evidence: its 2D boxes and cameras.
        gt: that split's ground truth, or a ``GTDir`` holding it with its frames and racks.
        frames: its Frames table.
        bike_racks: its bicycle racks (nuScenes).
        start: the starting calibration (default: the stage's, i.e. the lt3d-lf preset).
        step: search step of ``c``.
        max_steps: the most steps per class.
        protocol: the protocol whose AP is searched.
        progress: called per class with (class, start c, fitted c).

    Returns:
        A calibration with method "coordinate" recording the split's samples.
    """
    truth = as_gt_dir(gt, "fit_coordinate", frames=frames, bike_racks=bike_racks)
    gt = cast(Table, truth.gt)  # a Table, or what require_table names
    frames, bike_racks = truth.frames, truth.bike_racks
    base = start or stage.active_calibration
    stage, cfg = _search_setup(stage, base, lidar, evidence, gt, step, protocol)
    if cfg.taxonomy.name != base.taxonomy:
        raise LT3DError(
            f"calibrate: protocol '{protocol}' evaluates taxonomy '{cfg.taxonomy.name}' but the "
            f"calibration is for '{base.taxonomy}'"
        )
    matches = stage.match(lidar, evidence)
    current = base
    gt_classes = set(unique_strings(gt, "label"))
    # Only classes that some same-class match can use have a c that changes anything.
    n3 = column_codes(lidar, "label", matches.classes)[matches.box]
    same = n3 == matches.label_2d
    tunable = [
        c
        for i, c in enumerate(matches.classes)
        if c in gt_classes and c in current.classes and np.any(same & (n3 == i))
    ]
    for cls in tunable:

        def score(c: float, cls: str = cls, current: Calibration = current) -> float:
            return class_ap(
                stage.fuse(lidar, matches, current.with_class(cls, c=c)).table, gt, cls, cfg, frames, bike_racks
            )

        c0 = current.classes[cls].c
        best_c = coordinate_search(score, c0, step, max_steps)
        current = current.with_class(cls, c=best_c)
        if progress:
            progress(cls, c0, best_c)
    samples = tuple(lidar.sample_list())
    return replace(current, method="coordinate", samples=samples, samples_sha256=samples_digest(samples), source="")


THRESHOLD_BOUNDS = (0.01, 0.5)


def fit_thresholds(
    stage: LateFusion,
    lidar: Table,
    evidence: Evidence,
    gt: Table | GTDir,
    frames: Table | None = None,
    bike_racks: Table | None = None,
    calibration: Calibration | None = None,
    step: float = 0.01,
    max_steps: int = 30,
    protocol: str = "nuscenes-lt3d",
    progress: Callable[[str, float, float], None] | None = None,
) -> Calibration:
    """Per-class LiDAR score thresholds by coordinate search on this (calibration) split.

    Each class with GT here and LiDAR boxes starts from the stage's threshold for it
    (``min_lidar_score_per_class``, else ``min_lidar_score``) and moves by ``step`` within
    [0.01, 0.5] while its LCA 0 AP improves; every trial re-matches and re-fuses the whole table
    and evaluates that class. Returns ``calibration`` (default: the stage's) with
    ``lidar_thresholds`` set and the split's samples recorded. ``gt`` as for ``fit_coordinate``.
    """
    truth = as_gt_dir(gt, "fit_thresholds", frames=frames, bike_racks=bike_racks)
    gt = cast(Table, truth.gt)  # a Table, or what require_table names
    frames, bike_racks = truth.frames, truth.bike_racks
    cal = calibration or stage.active_calibration
    stage, cfg = _search_setup(stage, cal, lidar, evidence, gt, step, protocol)
    thresholds = dict(stage.min_lidar_score_per_class)
    present = set(unique_strings(gt, "label")) & set(unique_strings(lidar, "label"))
    for cls in [c for c in cfg.class_names if c in present]:

        def score(t: float, cls: str = cls) -> float:
            trial = replace(stage, min_lidar_score_per_class={**thresholds, cls: t})
            fused = trial.fuse(lidar, trial.match(lidar, evidence)).table
            return class_ap(fused, gt, cls, cfg, frames, bike_racks)

        t0 = thresholds.get(cls, stage.min_lidar_score)
        thresholds[cls] = coordinate_search(score, t0, step, max_steps, bounds=THRESHOLD_BOUNDS)
        if progress:
            progress(cls, t0, thresholds[cls])
    samples = tuple(lidar.sample_list())
    return replace(cal, lidar_thresholds=thresholds, samples=samples, samples_sha256=samples_digest(samples), source="")

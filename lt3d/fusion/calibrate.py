"""Fitting a late-fusion calibration on a held-out split (never the evaluated one).

``fit_coordinate`` is the follow-up's search (``main_tune.py``), run on a calibration split: per
class, starting from a value of ``c``, try ``c + step``; keep going up while the class's LCA 0 AP
(mean over the distance thresholds) improves; otherwise try ``c - step`` and keep going down; stop
at the first step that does not improve. The matches are computed once (they do not depend on
``c``); each trial re-fuses and evaluates that class alone, which is what makes it fast.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from lt3d.errors import LT3DError
from lt3d.eval import evaluate, load_config
from lt3d.fusion.calibration import Calibration, samples_digest
from lt3d.fusion.latefusion import LateFusion
from lt3d.fusion.stage import Evidence
from lt3d.tables.table import Table, column_codes, unique_strings


def class_ap(fused: Table, gt: Table, cls: str, cfg, frames: Table | None, bike_racks: Table | None) -> float:
    """LCA 0 AP of one class (mean over thresholds), evaluating that class's rows alone."""
    pred = fused.filter(fused.col("label").astype(str) == cls)
    truth = gt.filter(gt.col("label").astype(str) == cls)
    report = evaluate(truth, pred, cfg, frames=frames, bike_racks=bike_racks)
    return float(report.summary["mean_dist_aps"][cls])


def coordinate_search(objective: Callable[[float], float], start: float, step: float, max_steps: int = 50) -> float:
    """The follow-up's 1-D search: from ``start`` try ``+step`` repeatedly while the objective
    strictly improves; if the first upward step does not improve, go down instead (staying >= 0).
    Returns the last improving value (``start`` if none)."""
    best_c, best = start, objective(start)
    for direction in (+1, -1):
        c, moved = best_c, False
        for _ in range(max_steps):
            trial = round(c + direction * step, 6)
            if trial < 0:
                break
            value = objective(trial)
            if value <= best:
                break
            best_c, best, c, moved = trial, value, trial, True
        if moved:
            break  # improving upward: the follow-up does not also try downward
    return best_c


def fit_coordinate(stage: LateFusion, lidar: Table, evidence: Evidence, gt: Table, frames: Table | None,
                   bike_racks: Table | None = None, start: Calibration | None = None, step: float = 0.1,
                   max_steps: int = 50, protocol: str = "nuscenes-lt3d",
                   progress: Callable[[str, float, float], None] | None = None) -> Calibration:
    """Per-class ``c`` by coordinate search on this (calibration) split; ``p`` kept from ``start``.

    Args:
        stage: the late-fusion stage whose thresholds the calibration is for.
        lidar, evidence: the calibration split's LiDAR table and its 2D boxes + cameras.
        gt, frames, bike_racks: that split's ground truth.
        start: the starting calibration (default: the stage's, i.e. the lt3d-lf preset).
        step: search step of ``c``.
        progress: called per class with (class, start c, fitted c).

    Returns:
        A calibration with method "coordinate" recording the split's samples.
    """
    if not step > 0:
        raise LT3DError(f"calibrate: step must be > 0, got {step}")
    base = start or stage.active_calibration
    stage = replace(stage, calibration=base, allow_calibration_overlap=True)
    stage.check_inputs(lidar, evidence)
    cfg = replace(load_config(protocol), lca_levels=(0,), confusion=False)
    if cfg.taxonomy.name != base.taxonomy:
        raise LT3DError(f"calibrate: protocol '{protocol}' evaluates taxonomy '{cfg.taxonomy.name}' but the "
                        f"calibration is for '{base.taxonomy}'")
    matches = stage.match(lidar, evidence)
    current = base
    gt_classes = set(unique_strings(gt, "label"))
    # Only classes that some same-class match can use have a c that changes anything.
    n3 = column_codes(lidar, "label", matches.classes)[matches.box]
    same = n3 == matches.label_2d
    tunable = [c for i, c in enumerate(matches.classes)
               if c in gt_classes and c in current.classes and np.any(same & (n3 == i))]
    for cls in tunable:
        def score(c: float) -> float:
            return class_ap(stage.fuse(lidar, matches, current.with_class(cls, c=c)).table, gt, cls, cfg, frames,
                            bike_racks)

        c0 = current.classes[cls].c
        best_c = coordinate_search(score, c0, step, max_steps)
        current = current.with_class(cls, c=best_c)
        if progress:
            progress(cls, c0, best_c)
    samples = tuple(lidar.sample_list())
    return replace(current, method="coordinate", samples=samples, samples_sha256=samples_digest(samples), source="")

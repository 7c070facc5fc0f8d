"""``evaluate``: tables in, ``EvalReport`` out. Orchestration only; kernels live elsewhere."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any, cast

import numpy as np
import pyarrow as pa

from lt3d.errors import LT3DError
from lt3d.eval.bootstrap import (
    SceneDraws,
    check_bootstrap_options,
    interval_block,
    sample_scenes,
    scene_bootstrap,
    scene_of_samples,
)
from lt3d.eval.calibration_error import calibration_block
from lt3d.eval.config import TP_METRICS, EvalConfig, as_config
from lt3d.eval.details import details_table
from lt3d.eval.group_means import class_group_means, group_means
from lt3d.eval.inputs import EvalInputs, gt_in_taxonomy, prepare_inputs, restrict_to_range_bin
from lt3d.eval.metrics import ClassMetrics, compute_class_metrics, confusion_matrices, match_predictions
from lt3d.eval.protocol_choice import infer_protocol, labels_for_protocol
from lt3d.eval.report import EvalReport
from lt3d.eval.strata import check_strata_options, distance_strata_ignore, lidar_point_strata
from lt3d.tables.gt_dir import GTDir, as_gt_dir
from lt3d.tables.provenance import check_training_overlap
from lt3d.tables.schema import TableKind
from lt3d.tables.table import Table, require_table

Progress = Callable[[str], None]


def _th_key(threshold: float) -> str:
    return str(float(threshold))


def _ap_table(cm: ClassMetrics, cfg: EvalConfig, level: int) -> dict[str, dict[str, float]]:
    """Class -> threshold key ("0.5", ...) -> AP at one LCA level."""
    li = cfg.lca_levels.index(level)
    return {
        c: {_th_key(t): float(cm.ap[li, i, j]) for j, t in enumerate(cfg.dist_ths_m)}
        for i, c in enumerate(cfg.class_names)
    }


def _summary(cm: ClassMetrics, cfg: EvalConfig) -> dict[str, Any]:
    """The devkit's summary keys from LCA0, NDS included."""
    classes = cfg.class_names
    label_aps = _ap_table(cm, cfg, 0)
    mean_dist_aps = {c: float(np.mean(list(label_aps[c].values()))) for c in classes}
    mean_ap = float(np.mean(list(mean_dist_aps.values())))
    tp_errors = {}
    for m in TP_METRICS:
        values = np.array([cm.tp_errors[c][m] for c in classes], dtype=np.float64)
        tp_errors[m] = float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")
    tp_scores = {m: max(0.0, 1.0 - tp_errors[m]) if np.isfinite(tp_errors[m]) else 0.0 for m in TP_METRICS}
    nd_score = (cfg.mean_ap_weight * mean_ap + float(np.sum(list(tp_scores.values())))) / (
        cfg.mean_ap_weight + len(tp_scores)
    )
    return {
        "label_aps": label_aps,
        "mean_dist_aps": mean_dist_aps,
        "mean_ap": mean_ap,
        "label_tp_errors": cm.tp_errors,
        "tp_errors": tp_errors,
        "tp_scores": tp_scores,
        "nd_score": nd_score,
    }


def _lt3d_block(cm: ClassMetrics, cfg: EvalConfig) -> dict[str, Any]:
    classes = cfg.class_names
    lca_aps, mean_ap_lca = {}, {}
    per_class_mean = {}
    for li, level in enumerate(cfg.lca_levels):
        lca_aps[str(level)] = _ap_table(cm, cfg, level)
        per_class_mean[level] = cm.ap[li].mean(axis=1)
        mean_ap_lca[str(level)] = float(per_class_mean[level].mean())
    groups, groups_ap0, group_classes = group_means(per_class_mean, cm.npos, cfg)
    return {
        "lca_aps": lca_aps,
        "mean_ap_lca": mean_ap_lca,
        "groups": groups,
        "group_classes": group_classes,
        "groups_ap0": groups_ap0,
        "num_gt": {c: int(cm.npos[i]) for i, c in enumerate(classes)},
        "num_pred": {c: int(cm.npred[i]) for i, c in enumerate(classes)},
    }


def _per_range(
    inputs: EvalInputs, cfg: EvalConfig, edges_m: tuple[float, ...], progress: Progress
) -> tuple[dict[str, Any], dict[str, Any]]:
    per_range, per_range_map = {}, {}
    for lo, hi in zip(edges_m[:-1], edges_m[1:]):
        name = f"{lo:g}-{hi:g}"
        progress(f"range bin {name} m")
        cm = compute_class_metrics(restrict_to_range_bin(inputs, lo, hi), cfg, levels=(0,), with_tp=False)
        aps = cm.ap[0].mean(axis=1)
        per_range[name] = {c: float(aps[i]) for i, c in enumerate(cfg.class_names)}
        per_range_map[name] = float(aps.mean())
    return per_range, per_range_map


def class_and_group_aps(inputs: EvalInputs, cfg: EvalConfig) -> tuple[dict[str, float], dict[str, float]]:
    """(class -> mean-over-thresholds AP at LCA 0, group -> LCA 0 mAP as in the ``lt3d`` block's
    groups) of prepared inputs: what a sweep needs from each setting, without re-preparing the
    ground truth. LCA 0 only and no TP errors: the hierarchical levels' nearest-other-class search
    and the TP error arrays are most of an evaluation's time, and no sweep figure reads them (the
    LCA 0 APs do not depend on them).
    """
    cm = compute_class_metrics(inputs, cfg, levels=(0,), with_tp=False)
    per_class_mean = cm.ap[0].mean(axis=1)
    class_ap = {c: float(per_class_mean[i]) for i, c in enumerate(cfg.class_names)}
    return class_ap, class_group_means(per_class_mean, cm.npos, cfg)


def _range_edges(ranges_m: Iterable[float]) -> tuple[float, ...]:
    """``ranges_m`` as float edges: at least two, ascending, distances (>= 0; the last may be inf).
    Checked before any work: a NaN edge used to give an empty bin and exit 0.
    """
    try:
        edges = tuple(float(e) for e in ranges_m)
    except (TypeError, ValueError):
        raise LT3DError(f"`ranges_m`: expected numbers, got {ranges_m!r}") from None
    text = ",".join(map(str, edges))
    if len(edges) < 2 or any(not b > a for a, b in zip(edges[:-1], edges[1:])):
        raise LT3DError(f"`ranges_m` needs at least two ascending edges, got {text}")
    if not edges[0] >= 0 or any(not e < float("inf") for e in edges[:-1]):
        raise LT3DError(f"`ranges_m` edges are distances in metres (>= 0, only the last may be inf), got {text}")
    return edges


def evaluate(
    gt: Table | GTDir,
    pred: Table,
    protocol: str | EvalConfig | None = None,
    *,
    frames: Table | None = None,
    bike_racks: Table | None = None,
    ranges_m: tuple[float, ...] | None = None,
    allow_missing_samples: bool = False,
    allow_train_overlap: bool = False,
    max_boxes_policy: str = "error",
    bootstrap: int = 0,
    seed: int = 0,
    ci: float = 0.95,
    strata: str | None = None,
    strata_rule: str | None = None,
    details: bool = False,
    roi: pa.Table | dict[str, Any] | None = None,
    progress: Progress | None = None,
) -> EvalReport:
    """Evaluate predictions against ground truth under one protocol.

    Args:
        gt: Boxes3D ground truth (global frame with ``frames``, or ego frame); its
            ``num_lidar_pts``/``num_radar_pts`` drive the zero-point filter. Or a ``GTDir``
            (``lt3d.read_gt``), which brings its frames, bicycle racks and ROI along.
        pred: Boxes3D predictions in the same frame.
        protocol: "nuscenes", "nuscenes-lt3d", "av2-lt3d", or an ``EvalConfig``; None infers it
            from the labels (10 nuScenes classes -> nuscenes, LT3D -> nuscenes-lt3d, AV2 -> av2-lt3d;
            ``lt3d.eval.protocol_choice``) and the report's ``lt3d.protocol_inferred`` says why.
        frames: Frames table (ego poses; its samples are the evaluated split).
        bike_racks: Boxes3D of bicycle racks (nuScenes) for the bike-rack filter.
        ranges_m: ascending bin edges, e.g. (0, 20, 30, 40, 50), for the per-distance breakdown.
        allow_missing_samples: treat GT samples absent from the predictions as empty.
        allow_train_overlap: score predictions of a detector that trained on evaluated samples
            (by the training records ``detect`` writes into provenance; the report's
            ``lt3d.training_overlap`` lists what overlapped). Without it, that is an error.
        max_boxes_policy: "error" (default) or "truncate" (keep the top 500 per sample by score).
        bootstrap: scene-bootstrap replicates (0: none). The report's ``bootstrap`` block holds
            percentile intervals of mAP, NDS, every group and class at every LCA level
            (``report.ci("Few")``); scenes come from the frames table (``lt3d.eval.bootstrap``).
        seed: the bootstrap's random seed (two evaluations of one split with one seed draw the
            same scenes: ``lt3d.compare`` pairs on that).
        ci: the intervals' confidence level.
        strata: "lidar-points": AP per class and group for sparse and dense objects (each class
            split at its median in-box LiDAR point count), under ``lt3d["strata"]``.
        strata_rule: how GT outside a stratum counts (``lt3d.eval.strata``): "restrict" (the
            distance bins' default: both sides cut by ego distance) or "ignore" (a prediction
            near another stratum's GT is neither TP nor FP; the lidar-points rule). "ignore"
            applies to ``ranges_m`` too.
        details: keep every evaluated box's match, distance and TP/FP per threshold and LCA level
            (``report.box_details``, an Arrow table; ``report.write`` writes details.parquet;
            ``lt3d.eval.details``).
        roi: AV2 only: each log's drivable-area polygons (``GTDir.roi``, roi.parquet of a GT_DIR
            from ``lt3d-fuse gt --av2-root``). Both sides are then pruned to av2's region of
            interest, as LT3D evaluated AV2 (``lt3d.eval.av2_roi``): the AV2 metrics reproduce av2's
            ``eval_only_roi_instances=True``, and the LT3D figures score the boxes in the ROI.
        progress: called with a short message before each stage.

    Returns:
        The report; ``report.summary`` is metrics_summary.json.

    Raises:
        LT3DError: bad input (see ``prepare_inputs``) or bad options.
    """
    start = time.time()
    truth = as_gt_dir(gt, "evaluate", frames=frames, bike_racks=bike_racks, roi=roi)
    gt = cast(Table, truth.gt)  # a Table, or what require_table names
    frames, bike_racks, roi = truth.frames, truth.bike_racks, truth.roi
    edges = None if ranges_m is None else _range_edges(ranges_m)
    check_bootstrap_options(bootstrap, ci, seed)
    check_strata_options(strata, strata_rule)
    for name, value in (("gt", gt), ("pred", pred)):
        require_table(value, name, "evaluate", TableKind.BOXES3D)
    require_table(frames, "frames", "evaluate", TableKind.FRAMES, optional=True)
    require_table(bike_racks, "bike_racks", "evaluate", TableKind.BOXES3D, optional=True)
    inferred = None
    if protocol is None:
        protocol, inferred = infer_protocol(gt, pred)
    cfg = as_config(protocol, "evaluate")
    pred = labels_for_protocol(pred, cfg, "predictions")
    roi_masks = None
    if roi is not None:
        say_roi = progress or (lambda _msg: None)
        say_roi("region of interest (AV2 drivable area, dilated 5 m)")
        roi_masks, roi_block = _roi_masks(gt, pred, frames, roi)
        gt_full, pred_full = gt, pred
        gt, pred = gt.filter(roi_masks[0]), pred.filter(roi_masks[1])
    say = progress or (lambda _msg: None)
    say("checking and filtering inputs")
    inputs = prepare_inputs(
        gt,
        pred,
        cfg,
        frames,
        bike_racks,
        allow_missing_samples=allow_missing_samples,
        max_boxes_policy=max_boxes_policy,
    )
    overlap = check_training_overlap(pred, inputs.sample_tokens, allow=allow_train_overlap, command="eval")
    scene_of_sample = scene_of_samples(frames, inputs.sample_tokens) if bootstrap else None
    say(f"matching {len(inputs.pred)} predictions to {len(inputs.gt)} GT boxes")
    matched = match_predictions(inputs, cfg)
    cm = compute_class_metrics(inputs, cfg, matched=matched)
    summary = _summary(cm, cfg)
    lt3d = _lt3d_block(cm, cfg)
    lt3d["num_objects"] = _object_counts(gt, inputs, cfg)
    lt3d["group_definition"] = {g: list(members) for g, members in cfg.taxonomy.groups.items()}
    lt3d["calibration"] = calibration_block(inputs, cfg, matched)
    box_details = details_table(gt, inputs, cfg, matched) if details else None
    replicates = None
    if scene_of_sample is not None:
        draws = SceneDraws.draw(tuple(scene_of_sample.values()), bootstrap, seed)
        say(f"scene bootstrap: {bootstrap} replicates over {len(draws.scenes)} scenes")
        replicates = scene_bootstrap(inputs, cfg, matched, draws, sample_scenes(inputs, scene_of_sample, draws))
    if cfg.confusion:
        say("confusion matrices")
        lt3d["confusion"] = confusion_matrices(inputs, cfg)
    if edges is not None:
        if strata_rule == "ignore":
            say("distance bins (ignore rule)")
            lt3d["per_range"], lt3d["per_range_mean_ap"] = distance_strata_ignore(inputs, cfg, edges)
        else:
            lt3d["per_range"], lt3d["per_range_mean_ap"] = _per_range(inputs, cfg, edges, say)
        lt3d["per_range_rule"] = strata_rule or "restrict"
    if strata == "lidar-points":
        say("lidar-point strata")
        lt3d["strata"] = {"lidar-points": lidar_point_strata(gt, inputs, cfg)}
    lt3d["training_overlap"] = overlap
    lt3d["protocol_inferred"] = inferred
    summary["lt3d"] = lt3d
    if replicates is not None:
        summary["bootstrap"] = interval_block(replicates, cfg, ci, lt3d["num_objects"])
    if roi_masks is not None:
        summary["lt3d"]["roi"] = roi_block
    if cfg.av2_metrics:
        from lt3d.eval.av2_metric import evaluate_av2

        say("AV2 metrics")
        if roi_masks is None:
            summary["av2"] = evaluate_av2(
                gt, pred, cfg.class_names, max(cfg.class_range_m.values()), cfg.av2_max_dets_per_class
            )
        else:  # av2 caps the in-range detections before the ROI mask: the unpruned tables, masked
            summary["av2"] = evaluate_av2(
                gt_full,
                pred_full,
                cfg.class_names,
                max(cfg.class_range_m.values()),
                cfg.av2_max_dets_per_class,
                *roi_masks,
            )
    summary["eval_time"] = time.time() - start
    summary["cfg"] = cfg.serialize()
    # The devkit's ``meta`` is the results file's modality block; our counts go under ``lt3d``.
    results_meta = pred.extra.get("nuscenes_meta")
    summary["meta"] = dict(results_meta) if isinstance(results_meta, dict) else {}
    summary["lt3d"]["counts"] = {
        "num_samples": len(inputs.sample_tokens),
        "num_gt_evaluated": len(inputs.gt),
        "num_pred_evaluated": len(inputs.pred),
    }
    curves = {f"{c}:{t}": md for (c, t), md in cm.curves.items()}
    hier = {f"{c}:{t}/lca{level}": prec.tolist() for (level, c, t), prec in cm.hier_precision.items()}
    return EvalReport(
        summary=summary, details=curves, hier_details=hier, config=cfg, replicates=replicates, box_details=box_details
    )


def _roi_masks(
    gt: Table, pred: Table, frames: Table | None, roi: pa.Table | dict[str, Any]
) -> tuple[tuple[np.ndarray, np.ndarray], dict[str, Any]]:
    """((GT in ROI, predictions in ROI), the report's ``lt3d["roi"]`` block)."""
    from lt3d.eval.av2_roi import RoiRaster, roi_mask
    from lt3d.tables.roi import polygons_from_table

    if frames is None:
        raise LT3DError("roi: ROI pruning needs the frames table (each sweep's city pose)")
    polygons = polygons_from_table(roi) if not isinstance(roi, dict) else roi
    rasters = {log: RoiRaster.from_polygons(polys) for log, polys in polygons.items() if polys}
    logs = sorted(set(np.asarray(frames.col("scene")).astype(str)))
    masks = (roi_mask(gt, frames, rasters), roi_mask(pred, frames, rasters))
    block = {
        "applied": True,
        "rule": "any of the 8 vertices in av2's ROI raster (drivable area dilated 5 m)",
        "gt_kept": int(masks[0].sum()),
        "gt_total": len(gt),
        "pred_kept": int(masks[1].sum()),
        "pred_total": len(pred),
        "logs_without_map": [log for log in logs if log not in rasters],
    }
    return masks, block


def _object_counts(gt: Table, inputs: EvalInputs, cfg: EvalConfig) -> dict[str, int | None]:
    """Class -> distinct ``instance`` among the evaluated GT boxes (None without that column):
    keyframes of one object are one object, however many boxes they make.
    """
    gt = gt_in_taxonomy(gt, cfg)  # the table whose rows inputs.gt.row counts
    if not gt.has("instance"):
        return {c: None for c in cfg.class_names}
    instance = np.asarray(gt.col("instance")).astype(str)[inputs.gt.row]
    label = inputs.gt.label
    return {c: int(len(np.unique(instance[label == i]))) for i, c in enumerate(cfg.class_names)}

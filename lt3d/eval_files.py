"""The evaluators from files to a report folder: read the ground truth and the predictions, score
them, write the folder atomically (it appears whole or not at all).

What ``lt3d-fuse eval``, ``eval2d`` and ``compare`` do, and what the study does for each of its
scores: the report folder is checked before any file is read (an existing, non-empty one only
with ``overwrite``). Progress and notices go to callbacks; the callers print.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from lt3d.eval.compare import DEFAULT_REPLICATES

if TYPE_CHECKING:
    from lt3d.eval.compare import Comparison
    from lt3d.eval.config import EvalConfig
    from lt3d.eval.image.summary import Eval2DReport
    from lt3d.eval.report import EvalReport
    from lt3d.tables.gt_dir import GTDir

Say = Callable[[str], None]
# Opens the display of a run of ``total`` stages; yields ``say(message)`` as lt3d.evaluate's
# ``progress`` takes it (lt3d.cli.progress.stage_progress is one).
StageDisplay = Callable[[int], AbstractContextManager[Say]]


def _no_stages(total: int) -> AbstractContextManager[Say]:
    return nullcontext(lambda _message: None)


@dataclass(frozen=True)
class EvaluatedFiles:
    """What ``evaluate_files`` made: the report, the protocol it scored under, why that protocol
    where it was inferred (None: named by the caller), and the files written.
    """

    report: EvalReport
    cfg: EvalConfig
    protocol_inferred: str | None
    written: list[Path]


def read_gt_files(gt: str | Path, taxonomy: str | None = None) -> GTDir:
    """A GT_DIR (``lt3d-fuse gt``'s folder) or an AV2 labels feather (``annotations.feather``, or
    a labels feather as av2's evaluator takes: ego-frame boxes, no frames, and no region of
    interest, which needs the log's map).
    """
    from lt3d.tables.gt_dir import GTDir, read_gt_dir

    gt = Path(gt)
    if gt.is_file() and gt.suffix.lower() in (".feather", ".arrow"):
        from lt3d.convert.av2 import read_av2_boxes

        return GTDir(gt=read_av2_boxes(gt, taxonomy=taxonomy or "av2"), frames=None)
    return read_gt_dir(gt)


def evaluate_files(
    gt: str | Path,
    pred: str | Path,
    output: str | Path,
    *,
    protocol: str | None = None,
    config: str | Path | None = None,
    class_range: Mapping[str, float] | None = None,
    taxonomy: str | None = None,
    ranges_m: Sequence[float] | None = None,
    bootstrap: int = 0,
    seed: int = 0,
    ci: float = 0.95,
    strata: str | None = None,
    strata_rule: str | None = None,
    details: bool = False,
    roi: bool = True,
    allow_missing_samples: bool = False,
    allow_train_overlap: bool = False,
    max_boxes_policy: str = "error",
    plots: str = "summary",
    plot_format: str = "png",
    dpi: int = 150,
    overwrite: bool = False,
    notice: Say | None = None,
    stages: StageDisplay = _no_stages,
) -> EvaluatedFiles:
    """Score the predictions in ``pred`` (Boxes3D Parquet, nuScenes results JSON or an AV2
    feather) on ``gt`` (``read_gt_files``) and write the report folder ``output``
    (``EvalReport.write`` with ``plots``, ``plot_format`` and ``dpi``).

    ``protocol`` None infers it from the predictions' labels and says which and why through
    ``notice``; ``config``, ``class_range`` and ``taxonomy`` are ``load_config``'s. ``roi`` applies
    av2's region of interest where the protocol has AV2 metrics and the GT_DIR has one (a
    ``LT3DWarning`` says when it has none). The other options are ``lt3d.evaluate``'s; ``stages`` opens the display
    of its stages.
    """
    from lt3d.convert.formats import read_boxes3d
    from lt3d.errors import warn
    from lt3d.eval import evaluate, load_config
    from lt3d.eval.bootstrap import check_bootstrap_options
    from lt3d.eval.protocol_choice import infer_protocol, labels_for_protocol
    from lt3d.eval.strata import check_strata_options
    from lt3d.files import atomic_output_dir, check_report_folder, final_paths
    from lt3d.plotting import PlotStyle

    say = notice or (lambda _message: None)
    PlotStyle(plot_format, dpi)  # a bad dpi is refused before any work
    check_bootstrap_options(bootstrap, ci, seed)
    check_strata_options(strata, strata_rule)
    check_report_folder(output, overwrite)
    gt_dir = read_gt_files(gt, taxonomy)
    # String columns stay dictionary codes: the evaluator only maps them to codes and groups by them.
    predictions = read_boxes3d(pred, taxonomy=taxonomy, dictionary_strings=True)
    why = None
    if protocol is None:
        protocol, why = infer_protocol(gt_dir.table("gt"), predictions)
        say(f"protocol {protocol} ({why}; `protocol` chooses another)")
    cfg = load_config(protocol, config, dict(class_range) if class_range else None, taxonomy)
    predictions = labels_for_protocol(predictions, cfg, str(pred))
    roi_table = gt_dir.roi if cfg.av2_metrics and roi else None
    if cfg.av2_metrics and roi and gt_dir.roi is None:
        warn(
            f"no region-of-interest pruning: {gt} has no roi.parquet (a GT_DIR exported from the AV2 logs "
            "with their maps has one, and scores as LT3D and av2's defaults do)"
        )
    total = (
        2
        + int(bool(bootstrap))
        + int(strata is not None)
        + int(roi_table is not None)
        + int(cfg.confusion)
        + (len(ranges_m) - 1 if ranges_m else 0)
        + int(cfg.av2_metrics)
        + int(plots != "none")
    )
    with stages(total) as progress:
        report = evaluate(
            gt_dir.table("gt"),
            predictions,
            cfg,
            frames=gt_dir.frames,
            bike_racks=gt_dir.bike_racks,
            ranges_m=tuple(ranges_m) if ranges_m is not None else None,
            allow_missing_samples=allow_missing_samples,
            allow_train_overlap=allow_train_overlap,
            max_boxes_policy=max_boxes_policy,
            bootstrap=bootstrap,
            seed=seed,
            ci=ci,
            strata=strata,
            strata_rule=strata_rule,
            details=details,
            roi=roi_table,
            progress=progress,
        )
        report.summary["lt3d"]["protocol_inferred"] = why
        with atomic_output_dir(output) as tmp:
            if plots != "none":
                progress(f"plots ({plots})")
            written = final_paths(report.write(tmp, plots=plots, plot_format=plot_format, dpi=dpi), tmp, output)
    return EvaluatedFiles(report, cfg, why, written)


def evaluate_2d_files(
    gt: str | Path,
    pred: str | Path,
    output: str | Path,
    *,
    taxonomy: str = "nuscenes-lt3d",
    image_map: str | Path | None = None,
    allow_missing_samples: bool = False,
    allow_train_overlap: bool = False,
    plots: bool = True,
    plot_format: str = "png",
    dpi: int = 150,
    overwrite: bool = False,
) -> tuple[Eval2DReport, list[Path]]:
    """COCO-style 2D AP of the predictions in ``pred`` (a Boxes2D table, or a COCO results JSON
    whose image ids a COCO ``gt`` or ``image_map`` resolves) on ``gt`` (a GT_DIR with cameras and
    2D GT, or a COCO dataset JSON), written to the report folder ``output``.
    """
    from lt3d.errors import LT3DError
    from lt3d.eval.image.evaluate import evaluate_2d
    from lt3d.files import atomic_output_dir, check_report_folder, final_paths
    from lt3d.plotting import PlotStyle
    from lt3d.tables.gt_dir import read_gt_dir
    from lt3d.tables.io import read_parquet
    from lt3d.tables.schema import TableKind
    from lt3d.taxonomy import load_taxonomy

    gt, pred = Path(gt), Path(pred)
    PlotStyle(plot_format, dpi)  # a bad dpi is refused before any work
    check_report_folder(output, overwrite)
    tax = load_taxonomy(taxonomy)
    coco_gt = gt.suffix.lower() == ".json"
    if coco_gt:
        from lt3d.convert.coco import read_coco_ground_truth

        gt_dir = read_coco_ground_truth(gt, taxonomy)
    else:
        gt_dir = read_gt_dir(gt, two_d_only=True)
    if pred.suffix.lower() == ".json":
        from lt3d.convert.coco import read_coco_detections

        if coco_gt and image_map is not None:
            raise LT3DError("`image_map`: a COCO `gt` already maps its image ids; give one or the other")
        predictions = read_coco_detections(
            pred, taxonomy, image_map=gt if coco_gt else image_map, plain_images=coco_gt, cameras=gt_dir.cameras
        )
        # A COCO results list cannot list an image without detections: as pycocotools does, an
        # image it does not mention has none (the summary counts them: missing_samples).
        allow_missing_samples = True
    else:
        if image_map is not None:
            raise LT3DError("`image_map` applies to a COCO results `pred` only")
        predictions = read_parquet(pred, TableKind.BOXES2D, require_score=True)
    report = evaluate_2d(
        gt_dir, predictions, tax, allow_train_overlap=allow_train_overlap, allow_missing_samples=allow_missing_samples
    )
    with atomic_output_dir(output) as tmp:
        written = final_paths(report.write(tmp, plots=plots, plot_format=plot_format, dpi=dpi), tmp, output)
    return report, written


def compare_files(
    gt: str | Path,
    preds: Sequence[str | Path],
    output: str | Path,
    *,
    names: Sequence[str] | None = None,
    protocol: str | None = None,
    bootstrap: int = DEFAULT_REPLICATES,
    seed: int = 0,
    ci: float = 0.95,
    allow_missing_samples: bool = False,
    allow_train_overlap: bool = False,
    mean: bool = False,
    plots: bool = True,
    plot_format: str = "png",
    dpi: int = 150,
    overwrite: bool = False,
    progress: Say | None = None,
) -> tuple[Comparison, list[Path]]:
    """The tables in ``preds`` compared with the first on the GT_DIR ``gt`` (``lt3d.compare``: the
    same scene draws for every table; with ``mean`` their mean too), written to the report folder
    ``output``.
    """
    from lt3d.convert.formats import read_boxes3d
    from lt3d.eval.compare import compare
    from lt3d.files import atomic_output_dir, check_report_folder, final_paths
    from lt3d.tables.gt_dir import read_gt_dir

    check_report_folder(output, overwrite)
    gt_dir = read_gt_dir(gt)
    tables = [read_boxes3d(p, dictionary_strings=True) for p in preds]
    result = compare(
        gt_dir.table("gt"),
        *tables,
        protocol=protocol,
        names=names,
        frames=gt_dir.frames,
        bike_racks=gt_dir.bike_racks,
        bootstrap=bootstrap,
        seed=seed,
        ci=ci,
        allow_missing_samples=allow_missing_samples,
        allow_train_overlap=allow_train_overlap,
        mean=mean,
        progress=progress,
    )
    with atomic_output_dir(output) as tmp:
        written = final_paths(result.write(tmp, plots=plots, plot_format=plot_format, dpi=dpi), tmp, output)
    return result, written

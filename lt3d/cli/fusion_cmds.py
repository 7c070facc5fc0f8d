"""``filter``, ``rescore``, ``run`` and ``sweep``: the fusion commands."""

import json
from collections.abc import Iterable
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

if TYPE_CHECKING:
    from lt3d.fusion.latefusion import LateFusion
    from lt3d.fusion.stage import ComposableStage, StageSummary
    from lt3d.tables.table import Table

import typer

from lt3d.cli.app import app
from lt3d.cli.shared_options import DpiOpt, OverwriteOpt, PlotFormat, PlotFormatOpt, Protocol
from lt3d.errors import LT3DError
from lt3d.options import parse_floats

LidarOpt = Annotated[Path, typer.Option("--lidar", help="LiDAR detections: Boxes3D Parquet or nuScenes JSON.")]
RgbOpt = Annotated[Path | None, typer.Option("--rgb", help="RGB 3D detections: Boxes3D Parquet or nuScenes JSON.")]
Boxes2dOpt = Annotated[
    Path | None, typer.Option("--boxes2d", help="2D detections: Boxes2D Parquet, CSV or a folder of <token>@<CAM>.txt.")
]
CamerasOpt = Annotated[Path | None, typer.Option("--cameras", help="Cameras table (e.g. GT_DIR/cameras.parquet).")]
TaxonomyOpt = Annotated[
    str | None,
    typer.Option(
        help="Taxonomy of the input labels (name or JSON file): for JSON/CSV inputs and plain Parquet (default: the "
        "built-in one containing all labels); a table declaring another taxonomy is refused."
    ),
]
ImageMapOpt = Annotated[
    Path | None,
    typer.Option(
        "--image-map",
        help="For COCO results as --boxes2d: image id -> sample token and camera (a JSON map, or the COCO "
        "dataset file with 'images'; images named by their samples/CAM_*/ file resolve through the cameras).",
    ),
]
OutOpt = Annotated[
    Path | None,
    typer.Option(
        "-o",
        "--output",
        help="Output table (.parquet, or .json for nuScenes "
        "results); default: beside the LiDAR input, named after the stage.",
    ),
]


def print_summaries(summaries: "Iterable[StageSummary]") -> None:
    from rich.console import Console
    from rich.table import Table as RichTable

    console = Console(width=140)
    for summary in summaries:
        keys = list(summary.totals())
        table = RichTable(title=f"{summary.stage}: per-class summary")
        table.add_column("class")
        for key in keys:
            table.add_column(key, justify="right")
        for cls in sorted(summary.counts):
            table.add_row(cls, *[str(summary.counts[cls].get(k, 0)) for k in keys])
        table.add_row("total", *[str(v) for v in summary.totals().values()], style="bold")
        console.print(table)


def default_output(lidar: Path, stage: "ComposableStage") -> Path:
    """``cp.parquet`` + filter at 2 m -> ``cp.filter-r2.parquet`` beside the input (same format)."""
    from lt3d.convert.formats import BOXES3D_OUTPUT_SUFFIXES

    suffix = lidar.suffix.lower() if lidar.suffix.lower() in BOXES3D_OUTPUT_SUFFIXES else ".parquet"
    return lidar.with_name(f"{lidar.stem}.{stage.output_slug()}{suffix}")


def run_stage(
    stage: "ComposableStage",
    lidar: Path,
    evidence_paths: tuple[Path | None, Path | None, Path | None],
    output: Path | None,
    quiet: bool,
    taxonomy: str | None = None,
    overwrite: bool = False,
    command: str = "run",
    image_map: Path | None = None,
) -> None:
    """``fuse_files`` with the command's output default (beside the LiDAR input), the filtered
    classes said before the stage runs and the per-class summary after it.
    """
    from lt3d.fusion import Filter, Pipeline
    from lt3d.fusion.files import fuse_files

    output = output if output is not None else default_output(lidar, stage)
    rgb, boxes2d, cameras = evidence_paths

    def describe(lidar_table: "Table") -> None:
        for part in stage.stages if isinstance(stage, Pipeline) else (stage,):
            if isinstance(part, Filter):
                typer.echo(part.describe_classes(lidar_table.taxonomy))

    result, lidar_table = fuse_files(
        stage,
        lidar,
        output,
        rgb=rgb,
        boxes2d=boxes2d,
        cameras=cameras,
        taxonomy=taxonomy,
        image_map=image_map,
        overwrite=overwrite,
        tool=f"lt3d-fuse {command}",
        before=None if quiet else describe,
    )
    if not quiet:
        print_summaries(result.summaries)
    typer.echo(f"wrote {output}: {len(result.table)} of {len(lidar_table)} boxes")


@app.command("filter")
def filter_command(
    lidar: LidarOpt,
    rgb: Annotated[Path, typer.Option("--rgb", help="RGB 3D detections: Boxes3D Parquet or nuScenes JSON.")],
    output: OutOpt = None,
    *,
    radius: Annotated[float | None, typer.Option(help="Keep radius in metres [default: 2, or the preset's].")] = None,
    preset: Annotated[
        str | None,
        typer.Option(
            help="nuscenes-lt3d (8 m; filters 14 classes, car, adult, traffic_cone and barrier pass through) "
            "or av2-lt3d (12 m, 14 classes)."
        ),
    ] = None,
    classes: Annotated[
        str | None,
        typer.Option(
            help="Classes filtered, comma-separated; the others pass through [default: every class, or the preset's]."
        ),
    ] = None,
    radius_per_class: Annotated[
        str | None, typer.Option(help="adult=1,car=4 or a JSON file (e.g. sweep's best_radii.json).")
    ] = None,
    class_agnostic: Annotated[bool, typer.Option(help="An RGB detection of any class counts.")] = False,
    min_rgb_score: Annotated[float, typer.Option(help="Ignore RGB detections scoring below this.")] = 0.0,
    taxonomy: TaxonomyOpt = None,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Keep a LiDAR box only if an RGB detection of its class lies within the radius (KD-tree).

    Without --preset or --classes every class is filtered, cars included; the classes filtered and
    passed through are printed. The default output is beside the LiDAR input, named after the
    stage and its settings (cp.filter-r2.parquet).
    """
    from lt3d.fusion import Filter
    from lt3d.options import load_radius_per_class

    per_class = load_radius_per_class(radius_per_class) if radius_per_class else {}
    class_list = tuple(c for c in classes.split(",") if c) if classes else None
    if radius_per_class and Path(radius_per_class).is_file() and class_list is None:
        spec = json.loads(Path(radius_per_class).read_text())
        class_list = tuple(spec["classes"]) if "classes" in spec else None
    options = {
        "radius_m": radius,
        "classes": class_list,
        "radius_per_class_m": per_class or None,
        "class_agnostic": class_agnostic,
        "min_rgb_score": min_rgb_score,
    }
    if preset:
        stage = Filter.from_preset(preset, **options)
    else:
        stage = Filter(**{k: v for k, v in options.items() if v is not None})
    run_stage(stage, lidar, (rgb, None, None), output, quiet, taxonomy, overwrite, "filter")


@app.command("rescore")
def rescore_command(
    lidar: LidarOpt,
    cameras: Annotated[Path, typer.Option("--cameras", help="Cameras table (e.g. GT_DIR/cameras.parquet).")],
    output: OutOpt = None,
    *,
    boxes2d: Boxes2dOpt = None,
    rgb: Annotated[
        Path | None, typer.Option("--rgb", help="Camera-tagged RGB 3D detections, projected as 2D evidence.")
    ] = None,
    iou: Annotated[float, typer.Option(help="IoU needed with a 2D detection.")] = 0.5,
    up: Annotated[float, typer.Option(help="Score factor for a match.")] = 1.25,
    down: Annotated[float, typer.Option(help="Score factor for visible but unmatched boxes.")] = 0.75,
    class_agnostic: Annotated[bool, typer.Option(help="Match 2D detections of any class.")] = False,
    clip: Annotated[bool, typer.Option(help="Clip scores to [0, 1].")] = False,
    taxonomy: TaxonomyOpt = None,
    image_map: ImageMapOpt = None,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Project LiDAR boxes into the cameras; x up on a 2D match, x down when visible but unmatched."""
    from lt3d.fusion import Rescore

    if (boxes2d is None) == (rgb is None):
        raise LT3DError("rescore needs exactly one of --boxes2d or --rgb as 2D evidence")
    stage = Rescore(iou_threshold=iou, up_factor=up, down_factor=down, class_agnostic=class_agnostic, clip_scores=clip)
    run_stage(stage, lidar, (rgb, boxes2d, cameras), output, quiet, taxonomy, overwrite, "rescore", image_map)


class CalibrationMethod(str, Enum):
    coordinate = "coordinate"
    platt = "platt"


class Relabel(str, Enum):
    always = "always"
    same_superclass = "same-superclass"
    never = "never"


def late_fusion_stage(preset: str | None, calibration: Path | None, **params: Any) -> "LateFusion":
    from lt3d.fusion.calibration import Calibration
    from lt3d.fusion.latefusion import LateFusion

    if (preset is None) == (calibration is None):
        raise LT3DError("give exactly one of --preset lt3d-lf|lt3d-lf-ijcv or --calibration calib.json")
    params = {k: v for k, v in params.items() if v is not None}
    if calibration is not None:
        return LateFusion.from_calibration(Calibration.read(calibration), **params)
    return LateFusion.from_preset(str(preset), **params)


@app.command("latefuse")
def latefuse_command(
    lidar: LidarOpt,
    boxes2d: Annotated[
        Path, typer.Option("--boxes2d", help="2D detections: Boxes2D Parquet, CSV or a folder of <token>@<CAM>.txt.")
    ],
    cameras: Annotated[Path, typer.Option("--cameras", help="Cameras table (e.g. GT_DIR/cameras.parquet).")],
    output: OutOpt = None,
    *,
    preset: Annotated[
        str | None,
        typer.Option(
            help="lt3d-lf: the follow-up's published rule and calibration; lt3d-lf-ijcv: "
            "the IJCV release's final rule (57.0 mAP on nuScenes val)."
        ),
    ] = None,
    calibration: Annotated[
        Path | None,
        typer.Option(help="calib.json from `lt3d-fuse calibrate` (fitted on another split; its rule with it)."),
    ] = None,
    iou: Annotated[float | None, typer.Option(help="IoU a pair must exceed [0.5].")] = None,
    relabel: Annotated[
        Relabel | None, typer.Option(help="Relabel a LiDAR box matched by another class [always].")
    ] = None,
    unmatched_factor: Annotated[float | None, typer.Option(help="Score factor, visible but unmatched [0.3].")] = None,
    min_lidar_score: Annotated[float | None, typer.Option(help="Drop LiDAR boxes scoring <= this [0.1].")] = None,
    min_2d_score: Annotated[float | None, typer.Option(help="Ignore 2D boxes scoring < this [0.2].")] = None,
    allow_calibration_overlap: Annotated[
        bool, typer.Option(help="Fuse samples the calibration was fitted on (recorded in provenance).")
    ] = False,
    taxonomy: TaxonomyOpt = None,
    image_map: ImageMapOpt = None,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Calibrated late fusion in the image plane: match projected LiDAR boxes to 2D boxes one to one,
    fuse matched scores (Bayes), relabel, down-weight visible-but-unmatched boxes.
    """
    stage = late_fusion_stage(
        preset,
        calibration,
        iou_threshold=iou,
        relabel=relabel.value if relabel else None,
        unmatched_factor=unmatched_factor,
        min_lidar_score=min_lidar_score,
        min_2d_score=min_2d_score,
        allow_calibration_overlap=allow_calibration_overlap,
    )
    run_stage(stage, lidar, (None, boxes2d, cameras), output, quiet, taxonomy, overwrite, "latefuse", image_map)
    if calibration is None and preset is not None:
        # Its factors are published values tuned on real nuScenes val: say so where they are used.
        typer.echo(
            f"note: preset {preset}'s calibration factors were tuned on real nuScenes val by their "
            "authors (not fitted here); on other data fit your own on a held-out split (lt3d-fuse calibrate)",
            err=True,
        )


@app.command("calibrate")
def calibrate_command(
    lidar: LidarOpt,
    boxes2d: Annotated[Path, typer.Option("--boxes2d", help="2D detections of the calibration split.")],
    cameras: Annotated[Path, typer.Option("--cameras", help="Cameras table of the calibration split.")],
    gt: Annotated[Path, typer.Option("--gt", help="GT_DIR of the calibration split (never the evaluated one).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Calibration JSON to write.")],
    *,
    preset: Annotated[
        str,
        typer.Option(
            help="The rule calibrated: lt3d-lf or lt3d-lf-ijcv (whose per-class LiDAR thresholds are fitted too)."
        ),
    ] = "lt3d-lf",
    method: Annotated[
        CalibrationMethod,
        typer.Option(
            help="coordinate: the follow-up's search on c; platt: per-class logistic calibration of both scores."
        ),
    ] = CalibrationMethod.coordinate,
    start: Annotated[
        str | None, typer.Option(help="Starting calibration: a preset name or a calib.json [the --preset's].")
    ] = None,
    step: Annotated[float, typer.Option(help="Search step of the per-class factor c.")] = 0.1,
    threshold_step: Annotated[float, typer.Option(help="Search step of the per-class LiDAR thresholds.")] = 0.01,
    relabel: Annotated[
        Relabel | None, typer.Option(help="Relabel mode of the stage being calibrated [the preset's].")
    ] = None,
    iou: Annotated[
        float | None, typer.Option(help="IoU threshold of the stage being calibrated [the preset's].")
    ] = None,
    taxonomy: TaxonomyOpt = None,
    image_map: ImageMapOpt = None,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Fit late fusion's per-class c on a held-out split by the follow-up's coordinate search
    (objective: each class's LCA 0 AP there), and for lt3d-lf-ijcv its per-class LiDAR thresholds;
    the file records the split's samples and the rule.
    """
    from lt3d.fusion.files import calibrate_files

    fitted = calibrate_files(
        lidar,
        boxes2d,
        cameras,
        gt,
        output,
        preset=preset,
        method=method.value,
        start=start,
        step=step,
        threshold_step=threshold_step,
        relabel=relabel.value if relabel else None,
        iou=iou,
        taxonomy=taxonomy,
        image_map=image_map,
        overwrite=overwrite,
    )
    if not quiet:
        typer.echo("\n".join(fitted.notes))
    cal = fitted.calibration
    typer.echo(
        f"wrote {output}: {fitted.what} for {fitted.classes} class(es) on {len(cal.samples)} samples "
        f"(sha256 {cal.samples_sha256[:12]}...)"
    )


@app.command("run")
def run_command(
    lidar: LidarOpt,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Output table (.parquet or .json).")] = None,
    *,
    rgb: RgbOpt = None,
    boxes2d: Boxes2dOpt = None,
    cameras: CamerasOpt = None,
    stage: Annotated[
        list[str] | None, typer.Option("--stage", help="name:key=value,... e.g. filter:radius=2 (repeatable).")
    ] = None,
    pipeline: Annotated[Path | None, typer.Option(help="Pipeline TOML with [[stage]] tables.")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the resolved pipeline and stop.")] = False,
    taxonomy: TaxonomyOpt = None,
    image_map: ImageMapOpt = None,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Run a pipeline of stages given with --stage (in order) or --pipeline FILE."""
    from lt3d.fusion import Pipeline
    from lt3d.fusion.config import load_pipeline_toml, parse_stage_spec

    if bool(stage) == bool(pipeline):
        raise LT3DError("give the stages with --stage ... or --pipeline FILE (exactly one of them)")
    pipe = load_pipeline_toml(pipeline) if pipeline else Pipeline(tuple(parse_stage_spec(s) for s in stage or []))
    if dry_run:
        typer.echo(json.dumps(pipe.describe(), indent=1))
        return
    run_stage(pipe, lidar, (rgb, boxes2d, cameras), output, quiet, taxonomy, overwrite, "run", image_map)


@app.command("sweep")
def sweep_command(
    lidar: LidarOpt,
    rgb: Annotated[Path, typer.Option("--rgb", help="RGB 3D detections.")],
    gt: Annotated[Path, typer.Option("--gt", help="GT_DIR (gt.parquet, frames.parquet).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output folder.")],
    radii_m: Annotated[str, typer.Option("--radii", help="Radii in metres, comma-separated.")] = "0.5,1,2,4,8",
    *,
    protocol: Annotated[
        Protocol | None, typer.Option(help="Evaluation protocol [default: from the labels, as eval does; printed].")
    ] = None,
    preset: Annotated[str | None, typer.Option(help="Filter preset giving the filtered classes.")] = None,
    classes: Annotated[str | None, typer.Option(help="Classes filtered, comma-separated.")] = None,
    class_agnostic: Annotated[bool, typer.Option(help="Class-agnostic filter.")] = False,
    min_rgb_score: Annotated[float, typer.Option(help="Ignore RGB detections scoring below this.")] = 0.0,
    per_class: Annotated[bool, typer.Option("--per-class", help="Print per-class AP at every radius.")] = False,
    workers: Annotated[int | None, typer.Option(help="Parallel evaluation processes (default: CPU count).")] = None,
    taxonomy: TaxonomyOpt = None,
    plot_format: PlotFormatOpt = PlotFormat.png,
    dpi: DpiOpt = 150,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Evaluate the unfiltered baseline and the filter at each radius; report the best radii."""
    from lt3d.cli.progress import stage_progress
    from lt3d.cli.terms import Flag, in_command_terms
    from lt3d.fusion import Filter
    from lt3d.fusion.files import sweep_files

    radius_list = list(parse_floats(radii_m, "--radii") or ())  # their range: sweep_files checks it
    class_list = tuple(c for c in classes.split(",") if c) if classes else None
    options = {"classes": class_list, "class_agnostic": class_agnostic, "min_rgb_score": min_rgb_score}
    base = Filter.from_preset(preset, **options) if preset else Filter(**options)
    flags = {"protocol": Flag("--protocol")}
    with stage_progress("sweep", enabled=not quiet, total=len(radius_list) + 1) as say:
        result, written = sweep_files(
            lidar,
            rgb,
            gt,
            output,
            radius_list,
            base=base,
            protocol=protocol.value if protocol else None,
            taxonomy=taxonomy,
            workers=workers,
            plot_format=plot_format.value,
            dpi=dpi,
            overwrite=overwrite,
            notice=lambda line: typer.echo(f"sweep: {in_command_terms(line, flags)}"),
            progress=say,
        )
    for radius, groups, kept in zip(result.radii, result.groups, result.kept):
        name = "no filter" if radius is None else f"{radius:g} m"
        typer.echo(f"{name:>10s}  kept {kept:>8d}  " + "  ".join(f"{g} {v:.4f}" for g, v in groups.items()))
        if per_class:
            ap = result.class_ap[result.radii.index(radius)]
            typer.echo("            " + "  ".join(f"{c} {v:.3f}" for c, v in ap.items()))
    best = result.best_radius_m
    typer.echo(f"best radius overall: {'no filter' if best is None else f'{best:g} m'}")
    typer.echo("best radius per class: " + ", ".join(f"{c} {why}" for c, why in result.best_radius_choice().items()))
    typer.echo(f"wrote {', '.join(p.name for p in written)} to {output} (best_radii.json: use with --radius-per-class)")


@app.command("ensemble")
def ensemble_command(
    tables: Annotated[
        list[Path],
        typer.Argument(
            help="Two or more Boxes3D tables of the same samples (Parquet, nuScenes results JSON, AV2 feather)."
        ),
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output table (.parquet or .json).")],
    *,
    method: Annotated[str, typer.Option(help="wbf (weighted boxes fusion), nms or soft-nms.")] = "wbf",
    iou: Annotated[
        float, typer.Option(help="Rotated BEV IoU above which boxes cluster (wbf) or suppress (nms).")
    ] = 0.55,
    score: Annotated[
        str,
        typer.Option(help="WBF's fused score: avg, max, box-and-model-avg or absent-model-aware-avg (all in [0, 1])."),
    ] = "avg",
    weights: Annotated[str | None, typer.Option(help="A weight per table, comma-separated, e.g. 2,1.")] = None,
    class_agnostic: Annotated[
        bool, typer.Option("--class-agnostic", help="Cluster boxes of every class together.")
    ] = False,
    skip_score: Annotated[float, typer.Option(help="Drop boxes scoring below this first.")] = 0.0,
    max_per_sample: Annotated[
        int,
        typer.Option(help="Keep each sample's top-scoring boxes up to this many (the nuScenes limit); 0 keeps all."),
    ] = 500,
    taxonomy: TaxonomyOpt = None,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Fuse several 3D detection tables: weighted boxes fusion with rotated IoU (or NMS / soft-NMS)."""
    from lt3d.fusion.ensemble import Ensemble
    from lt3d.fusion.files import ensemble_files

    if len(tables) < 2:
        raise LT3DError("ensemble needs two or more tables")
    if max_per_sample < 0:
        raise LT3DError(f"--max-per-sample must be >= 0 (0 keeps all), got {max_per_sample}")
    weight_list = None
    if weights is not None:
        weight_list = tuple(parse_floats(weights, "--weights") or ())
        if len(weight_list) != len(tables):
            raise LT3DError(f"--weights gives {len(weight_list)} weight(s) for {len(tables)} tables")
    stage = Ensemble(
        method=method,
        iou_threshold=iou,
        score=score,
        weights=weight_list,
        class_agnostic=class_agnostic,
        skip_score=skip_score,
        max_per_sample=max_per_sample or None,
    )
    result, input_boxes = ensemble_files(stage, tables, output, taxonomy=taxonomy, overwrite=overwrite)
    if not quiet:
        print_summaries(result.summaries)
    typer.echo(f"wrote {output}: {len(result.table)} boxes fused from {input_boxes} of {len(tables)} tables")

"""``lt3d-fuse eval``: score a detection table against a GT_DIR."""

from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

if TYPE_CHECKING:
    from lt3d.eval.config import EvalConfig

import typer

from lt3d.cli.app import app
from lt3d.cli.shared_options import (
    BootstrapOpt,
    BootstrapSeedOpt,
    CiOpt,
    DpiOpt,
    NoPlotsOpt,
    OverwriteOpt,
    PlotFormat,
    PlotFormatOpt,
    PlotSet,
    PlotsOpt,
    Protocol,
    plot_set,
)
from lt3d.options import parse_class_values, parse_floats


class StrataKind(str, Enum):
    lidar_points = "lidar-points"


class StrataRule(str, Enum):
    restrict = "restrict"
    ignore = "ignore"


class MaxBoxesPolicy(str, Enum):
    error = "error"
    truncate = "truncate"


DEVKIT_ERR_NAMES = {
    "trans_err": "mATE",
    "scale_err": "mASE",
    "orient_err": "mAOE",
    "vel_err": "mAVE",
    "attr_err": "mAAE",
}


def print_devkit_block(summary: dict[str, Any]) -> None:
    """The summary lines nuscenes-devkit's NuScenesEval.main prints, in its format, so logs grep
    the same (its per-class table is the one above, printed once).
    """
    print(f"mAP: {summary['mean_ap']:.4f}")
    for name, value in summary["tp_errors"].items():
        print(f"{DEVKIT_ERR_NAMES[name]}: {value:.4f}")
    print(f"NDS: {summary['nd_score']:.4f}")
    print(f"Eval time: {summary['eval_time']:.1f}s")


def print_av2_block(av2: dict[str, Any]) -> None:
    """av2's own summary (what its ``evaluate`` returns): AP, ATE, ASE, AOE, CDS per class and on average."""
    keys = ("AP", "ATE", "ASE", "AOE", "CDS")
    avg = av2["AVERAGE_METRICS"]
    print("AV2 metrics (av2-api's definitions): " + "  ".join(f"{k} {avg[k]:.3f}" for k in keys))
    print("Object Class\t" + "\t".join(keys))
    for cls, row in av2.items():
        if cls != "AVERAGE_METRICS":
            print(f"{cls}\t" + "\t".join(f"{row[k]:.3f}" for k in keys))


def print_report(summary: dict[str, Any], cfg: "EvalConfig") -> None:
    """Per-class table (AP per LCA level, TP errors) and the group summary on stdout."""
    from rich.console import Console
    from rich.table import Table as RichTable

    from lt3d.eval.numbers import format_ap

    lt3d = summary["lt3d"]
    table = RichTable(title=f"{cfg.name}: per-class results", show_lines=False)
    table.add_column("class")
    for level in cfg.lca_levels:
        table.add_column(f"AP LCA{level}", justify="right")
    for m in ("ATE", "ASE", "AOE", "AVE", "AAE"):
        table.add_column(m, justify="right")
    table.add_column("GT boxes", justify="right")
    table.add_column("objects", justify="right")
    keys = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
    objects = lt3d.get("num_objects", {})
    for cls in cfg.class_names:
        aps = [sum(lt3d["lca_aps"][str(lv)][cls].values()) / len(cfg.dist_ths_m) for lv in cfg.lca_levels]
        errs = [summary["label_tp_errors"][cls][k] for k in keys]
        n_obj = objects.get(cls)
        # AV2 has no attributes and our AV2 tables no velocities: AVE and AAE would be placeholders
        cells = [
            "n/a" if "av2" in summary and k in ("vel_err", "attr_err") else "nan" if e != e else f"{e:.3f}"
            for k, e in zip(keys, errs)
        ]
        table.add_row(
            cls, *[f"{a:.3f}" for a in aps], *cells, str(lt3d["num_gt"][cls]), "?" if n_obj is None else str(n_obj)
        )
    console = Console(width=160)
    console.print(table)
    boot = summary.get("bootstrap")
    title = "group mAP (classes with GT; n/a: none)"
    if boot is not None:
        title += (
            f"; [{boot['level']:.0%} scene-bootstrap interval, {boot['replicates']} draws of "
            f"{boot['num_scenes']} scenes]"
        )
    groups = RichTable(title=title, caption="devkit rule: a class without GT counts as AP 0 (mAP, groups_ap0)")
    groups.add_column("group")
    for level in cfg.lca_levels:
        groups.add_column(f"LCA{level}", justify="right")
    groups.add_column("classes with GT", justify="right")
    groups.add_column("AP0-rule LCA0", justify="right")
    objects = lt3d.get("num_objects", {})
    members = {**lt3d.get("group_definition", {}), "All": list(cfg.class_names)}
    groups.add_column("objects", justify="right")

    def cell(value: float, level: int, group: str) -> str:
        if boot is None:
            return format_ap(value, 4)
        band = (boot if level == 0 else boot["lca"][str(level)])["groups"][group]
        return f"{format_ap(value, 4)} [{format_ap(band['lo'], 4)}, {format_ap(band['hi'], 4)}]"

    for group, values in lt3d["groups"].items():
        n = lt3d["group_classes"][group]
        counts = [objects.get(c) for c in members.get(group, [])]
        n_obj = "?" if any(c is None for c in counts) else str(sum(counts))
        groups.add_row(
            group,
            *[cell(values[str(lv)], lv, group) for lv in cfg.lca_levels],
            f"{n['averaged']}/{n['classes']}",
            format_ap(lt3d["groups_ap0"][group]["0"], 4),
            n_obj,
        )
    console.print(groups)
    if boot is not None:
        for where, note in boot["notes"].items():
            console.print(f"note ({where}): {note}")
        if "av2" not in summary:
            console.print(
                f"mAP [{boot['mean_ap']['lo']:.4f}, {boot['mean_ap']['hi']:.4f}]   "
                f"NDS [{boot['nd_score']['lo']:.4f}, {boot['nd_score']['hi']:.4f}] ({boot['level']:.0%})"
            )
    if "av2" in summary:
        # AV2 has no attributes and our AV2 exports no velocities: an NDS would be built from
        # AVE = AAE = 1 placeholders, so the AV2 protocol reports av2's own metrics and no NDS.
        console.print(f"mAP (LCA=0) {summary['mean_ap']:.4f}   (no NDS: the AV2 protocol's summary is av2's CDS)")
        print_av2_block(summary["av2"])
    else:
        console.print(f"mAP (LCA=0) {summary['mean_ap']:.4f}   NDS {summary['nd_score']:.4f}")
        print_devkit_block(summary)
    if "per_range_mean_ap" in lt3d:
        console.print(
            "mAP per distance bin: " + "  ".join(f"{b} m: {v:.4f}" for b, v in lt3d["per_range_mean_ap"].items())
        )


@app.command("eval")
def eval_command(
    gt: Annotated[
        Path,
        typer.Option(
            "--gt", help="GT_DIR with gt.parquet and frames.parquet (from `lt3d-fuse gt`), or an AV2 labels feather."
        ),
    ],
    pred: Annotated[
        Path, typer.Option("--pred", help="Predictions: Boxes3D Parquet, nuScenes results JSON or an AV2 feather.")
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output folder for metrics and plots.")],
    *,
    protocol: Annotated[
        Protocol | None,
        typer.Option(
            help="Evaluation protocol [default: from the predictions' labels: the 10 nuScenes classes -> nuscenes, "
            "LT3D classes -> nuscenes-lt3d, AV2 classes -> av2-lt3d; printed]."
        ),
    ] = None,
    ranges_m: Annotated[
        str | None, typer.Option("--ranges", help="Distance-bin edges in metres, e.g. 0,20,30,40,50.")
    ] = None,
    config: Annotated[Path | None, typer.Option(help="JSON file overriding protocol settings.")] = None,
    class_range: Annotated[str | None, typer.Option(help="Per-class ranges, e.g. car=30,adult=20.")] = None,
    taxonomy: Annotated[Path | None, typer.Option(help="A custom taxonomy JSON file.")] = None,
    plots: PlotsOpt = PlotSet.summary,
    no_plots: NoPlotsOpt = False,
    plot_format: PlotFormatOpt = PlotFormat.png,
    dpi: DpiOpt = 150,
    allow_missing_samples: Annotated[
        bool, typer.Option(help="Treat GT samples absent from the predictions as empty.")
    ] = False,
    allow_train_overlap: Annotated[
        bool,
        typer.Option(help="Score a detector on samples it trained on (refused by default; recorded in the report)."),
    ] = False,
    max_boxes_policy: Annotated[
        MaxBoxesPolicy, typer.Option(help="More than 500 boxes in a sample: error or keep the top 500.")
    ] = MaxBoxesPolicy.error,
    bootstrap: BootstrapOpt = 0,
    seed: BootstrapSeedOpt = 0,
    ci: CiOpt = 0.95,
    strata: Annotated[
        StrataKind | None,
        typer.Option(
            help="lidar-points: AP per class and group for sparse and dense GT (each class split at its median "
            "num_lidar_pts), under lt3d.strata."
        ),
    ] = None,
    strata_rule: Annotated[
        StrataRule | None,
        typer.Option(
            help="GT outside a stratum: restrict (cut both sides by distance; the --ranges default) or ignore (a "
            "prediction near another stratum's GT is neither TP nor FP; applies to --ranges too) [default: "
            "restrict for --ranges, ignore for --strata]."
        ),
    ] = None,
    details: Annotated[
        bool,
        typer.Option(
            "--details",
            help="Write details.parquet: every evaluated box's match, distance and TP/FP per threshold and LCA level.",
        ),
    ] = False,
    no_roi: Annotated[
        bool,
        typer.Option(
            "--no-roi",
            help="av2-lt3d: score every box, not only those in av2's region "
            "of interest (applied by default when the GT_DIR has roi.parquet).",
        ),
    ] = False,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display or table.")] = False,
) -> None:
    """Evaluate predictions: nuScenes mAP/NDS, LCA 0/1/2 hierarchical AP, groups, confusion, AV2."""
    from functools import partial

    from lt3d.cli.progress import stage_progress
    from lt3d.cli.terms import Flag, in_command_terms
    from lt3d.eval_files import evaluate_files

    flags = {"protocol": Flag("--protocol")}
    result = evaluate_files(
        gt,
        pred,
        output,
        protocol=protocol.value if protocol else None,
        config=config,
        class_range=parse_class_values(class_range, "--class-range") or None,
        taxonomy=str(taxonomy) if taxonomy else None,
        ranges_m=parse_floats(ranges_m, "--ranges"),
        bootstrap=bootstrap,
        seed=seed,
        ci=ci,
        strata=strata.value if strata else None,
        strata_rule=strata_rule.value if strata_rule else None,
        details=details,
        roi=not no_roi,
        allow_missing_samples=allow_missing_samples,
        allow_train_overlap=allow_train_overlap,
        max_boxes_policy=max_boxes_policy.value,
        plots=plot_set(plots, no_plots),
        plot_format=plot_format.value,
        dpi=dpi,
        overwrite=overwrite,
        notice=lambda line: typer.echo(f"eval: {in_command_terms(line, flags)}"),
        stages=partial(stage_progress, "eval", not quiet),
    )
    if not quiet:
        print_report(result.report.summary, result.cfg)
    typer.echo(f"wrote {len(result.written)} files to {output}")


@app.command("eval2d")
def eval2d_command(
    gt: Annotated[
        Path,
        typer.Option(
            "--gt",
            help="GT_DIR with cameras.parquet and gt2d.parquet (from `lt3d-fuse gt`; "
            "gt.parquet is not needed), or a COCO dataset JSON (images, annotations, categories).",
        ),
    ],
    pred: Annotated[
        Path,
        typer.Option(
            "--pred",
            help="Predictions: a Boxes2D Parquet table, or a COCO results JSON "
            "([{image_id, category_id, bbox, score}]) whose image ids are those of a COCO "
            "--gt or of --image-map.",
        ),
    ],
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Output folder for metrics_summary.json and PR plots.")
    ],
    *,
    taxonomy: Annotated[str, typer.Option(help="Taxonomy of the labels (its classes and groups).")] = "nuscenes-lt3d",
    plots: Annotated[
        PlotSet, typer.Option("--plots", help="PR curves per group (summary and all) or none.")
    ] = PlotSet.summary,
    no_plots: NoPlotsOpt = False,
    plot_format: PlotFormatOpt = PlotFormat.png,
    dpi: DpiOpt = 150,
    allow_train_overlap: Annotated[
        bool,
        typer.Option(help="Score a detector on samples it trained on (refused by default; recorded in the report)."),
    ] = False,
    allow_missing_samples: Annotated[
        bool, typer.Option(help="Treat GT samples absent from the predictions as empty (refused by default).")
    ] = False,
    image_map: Annotated[
        Path | None,
        typer.Option(
            help="For a COCO results --pred with a GT_DIR: image id -> sample token and camera (a JSON map, or a COCO "
            "dataset file with 'images')."
        ),
    ] = None,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No table on stdout.")] = False,
) -> None:
    """COCO-style 2D AP (AP@0.5, AP@[.5:.95]) per class, Many/Medium/Few group and camera."""
    import time

    from lt3d.eval_files import evaluate_2d_files

    start = time.time()
    report, written = evaluate_2d_files(
        gt,
        pred,
        output,
        taxonomy=taxonomy,
        image_map=image_map,
        allow_missing_samples=allow_missing_samples,
        allow_train_overlap=allow_train_overlap,
        plots=plot_set(plots, no_plots) != "none",
        plot_format=plot_format.value,
        dpi=dpi,
        overwrite=overwrite,
    )
    s = report.summary
    if not quiet:
        from rich.console import Console
        from rich.table import Table as RichTable

        table = RichTable(title="eval2d: COCO AP per class")
        for col in ("class", "AP@[.5:.95]", "AP@0.5", "GT"):
            table.add_column(col, justify="left" if col == "class" else "right")
        for cls, ap in s["ap"].items():
            table.add_row(cls, f"{ap:.4f}", f"{s['ap50'][cls]:.4f}", str(s["num_gt"][cls]))
        for name, g in s["groups"].items():
            table.add_row(f"[b]{name}[/b]", f"{g['ap']:.4f}", f"{g['ap50']:.4f}", "")
        Console(width=120).print(table)
    typer.echo(
        f"mAP@[.5:.95] {s['mean_ap']:.4f}  mAP@0.5 {s['mean_ap50']:.4f} on {s['num_images']} images "
        f"({s['num_pred']} predictions) in {time.time() - start:.1f} s; wrote {len(written)} files to {output}"
    )

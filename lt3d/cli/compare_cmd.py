"""``lt3d-fuse compare``: two or more detection tables on one GT_DIR, paired over the same scene draws."""

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

if TYPE_CHECKING:
    from lt3d.plotting import PlotStyle

import typer

from lt3d.cli.app import app
from lt3d.cli.shared_options import BootstrapSeedOpt, CiOpt, DpiOpt, OverwriteOpt, PlotFormat, PlotFormatOpt, Protocol
from lt3d.errors import LT3DError

REPORT_FILES = ("compare.json", "compare.md")


@app.command("compare")
def compare_command(
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Output folder: compare.json, compare.md, the figure.")
    ],
    gt: Annotated[
        Path | None,
        typer.Option("--gt", help="GT_DIR with gt.parquet and frames.parquet (from `lt3d-fuse gt`), with --pred."),
    ] = None,
    pred: Annotated[
        list[Path] | None,
        typer.Option(
            "--pred",
            help="A prediction table (Parquet or nuScenes results JSON); give it twice or more: the first is "
            "the baseline A, each other is compared with it.",
        ),
    ] = None,
    *,
    report: Annotated[
        list[Path] | None,
        typer.Option(
            "--report",
            help="Instead of --gt/--pred: saved report folders (from eval), side by side in a table (their "
            "own intervals where they have them; unpaired).",
        ),
    ] = None,
    format: Annotated[
        str, typer.Option("--format", help="With --report: table.md, table.tex or table.csv (md, latex, csv).")
    ] = "md",
    names: Annotated[
        str | None,
        typer.Option(
            help="A name per --pred, comma-separated [default: the file names, or A,B,C,... where two share one]."
        ),
    ] = None,
    bootstrap: Annotated[int, typer.Option("--bootstrap", help="Scene-bootstrap replicates (>= 1).")] = 1000,
    seed: BootstrapSeedOpt = 0,
    ci: CiOpt = 0.95,
    protocol: Annotated[
        Protocol | None,
        typer.Option(help="Evaluation protocol [default: inferred from the baseline's labels, as eval does]."),
    ] = None,
    no_plots: Annotated[bool, typer.Option("--no-plots", help="No figure.")] = False,
    plot_format: PlotFormatOpt = PlotFormat.png,
    dpi: DpiOpt = 150,
    allow_missing_samples: Annotated[bool, typer.Option(help="Treat GT samples absent from a table as empty.")] = False,
    allow_train_overlap: Annotated[
        bool,
        typer.Option(help="Score a detector on samples it trained on (refused by default; recorded in the report)."),
    ] = False,
    mean: Annotated[
        bool,
        typer.Option(
            "--mean",
            help="Also the tables' mean (one method's training seeds, say) per group and class, with the "
            "interval of its per-draw means (compare.json 'mean').",
        ),
    ] = False,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No table on stdout.")] = False,
) -> None:
    """Paired comparison: each table minus the first per group and class, with scene-bootstrap intervals."""
    from lt3d.eval.bootstrap import check_bootstrap_options
    from lt3d.eval_files import compare_files
    from lt3d.plotting import PlotStyle

    style = PlotStyle(plot_format.value, dpi)  # checks --dpi before any work
    if report:
        if gt is not None or pred:
            raise LT3DError("give either --report folders or --gt with --pred, not both")
        if mean:  # saved reports keep no per-draw figures to average
            raise LT3DError("--mean needs the tables (--gt with --pred) scored on the same draws, not --report folders")
        _compare_reports(report, names, format, output, overwrite, not no_plots, style, quiet)
        return
    if gt is None or not pred:
        raise LT3DError("compare needs --gt and --pred (twice or more), or --report folders")
    check_bootstrap_options(bootstrap, ci, seed)
    if bootstrap < 1:
        raise LT3DError("--bootstrap: a paired comparison needs at least 1 replicate")
    if len(pred) < 2:
        raise LT3DError("compare needs --pred at least twice: the baseline and a table to compare with it")
    name_list = [n.strip() for n in names.split(",")] if names else None
    if name_list is not None and len(name_list) != len(pred):
        raise LT3DError(f"--names gives {len(name_list)} name(s) for {len(pred)} --pred tables")
    if name_list is None and len({p.stem for p in pred}) == len(pred):
        name_list = [p.stem for p in pred]  # the files' names where they tell the tables apart
    result, written = compare_files(
        gt,
        pred,
        output,
        names=name_list,
        protocol=protocol.value if protocol else None,
        bootstrap=bootstrap,
        seed=seed,
        ci=ci,
        allow_missing_samples=allow_missing_samples,
        allow_train_overlap=allow_train_overlap,
        mean=mean,
        plots=not no_plots,
        plot_format=plot_format.value,
        dpi=dpi,
        overwrite=overwrite,
        progress=None if quiet else (lambda msg: typer.echo(f"compare: {msg}", err=True)),
    )
    if not quiet:
        typer.echo(result.markdown())
        for where, note in result.summary["bootstrap"]["notes"].items():
            typer.echo(f"note ({where}): {note}")
    typer.echo(f"wrote {len(written)} files to {output}")


def _compare_reports(
    folders: list[Path],
    names: str | None,
    fmt: str,
    output: Path,
    overwrite: bool,
    plots: bool,
    style: "PlotStyle",
    quiet: bool,
) -> None:
    from lt3d.eval.compare import FORMATS, plot_per_class_bars, table_of_reports
    from lt3d.eval.report import read_report
    from lt3d.files import atomic_output_dir, check_report_folder, write_text

    if fmt not in FORMATS:
        raise LT3DError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    name_list = [n.strip() for n in names.split(",")] if names else [f.name for f in folders]
    if len(name_list) != len(folders):
        raise LT3DError(f"--names gives {len(name_list)} name(s) for {len(folders)} --report folders")
    check_report_folder(output, overwrite)
    table = table_of_reports([read_report(f) for f in folders], name_list)
    text = table.render(fmt)
    suffix = {"md": "md", "latex": "tex", "csv": "csv"}[fmt]
    with atomic_output_dir(output) as tmp:
        write_text(tmp / f"table.{suffix}", text)
        written = 1
        if plots:
            plot_per_class_bars(table, tmp / "per_class", style)
            written += 1
    if not quiet:
        typer.echo(text)
    typer.echo(f"wrote {written} files to {output}")

"""``lt3d-fuse compare``: two or more detection tables on one GT_DIR, paired over the same scene draws."""

from pathlib import Path
from typing import Annotated, Optional

import typer

from lt3d.cli import app
from lt3d.cli.eval_cmd import Protocol
from lt3d.cli.shared_options import BootstrapSeedOpt, CiOpt, DpiOpt, OverwriteOpt, PlotFormat, PlotFormatOpt
from lt3d.errors import LT3DError

REPORT_FILES = ("compare.json", "compare.md")


@app.command("compare")
def compare_command(
    gt: Annotated[Path, typer.Option("--gt", help="GT_DIR with gt.parquet and frames.parquet (from `lt3d-fuse gt`).")],
    pred: Annotated[list[Path], typer.Option(
        "--pred", help="A prediction table (Parquet or nuScenes results JSON); give it twice or more: the first is "
        "the baseline A, each other is compared with it.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output folder: compare.json, compare.md, the figure.")],
    *,
    names: Annotated[Optional[str], typer.Option(help="A name per --pred, comma-separated [default: the file names, or A,B,C,... where two share one].")] = None,
    bootstrap: Annotated[int, typer.Option("--bootstrap", help="Scene-bootstrap replicates (>= 1).")] = 1000,
    seed: BootstrapSeedOpt = 0,
    ci: CiOpt = 0.95,
    protocol: Annotated[Optional[Protocol], typer.Option(
        help="Evaluation protocol [default: inferred from the baseline's labels, as eval does].")] = None,
    no_plots: Annotated[bool, typer.Option("--no-plots", help="No figure.")] = False,
    plot_format: PlotFormatOpt = PlotFormat.png,
    dpi: DpiOpt = 150,
    allow_missing_samples: Annotated[bool, typer.Option(help="Treat GT samples absent from a table as empty.")] = False,
    allow_train_overlap: Annotated[bool, typer.Option(
        help="Score a detector on samples it trained on (refused by default; recorded in the report).")] = False,
    overwrite: OverwriteOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No table on stdout.")] = False,
) -> None:
    """Paired comparison: each table minus the first per group and class, with scene-bootstrap intervals."""
    from lt3d.convert.formats import read_boxes3d
    from lt3d.eval.bootstrap import check_bootstrap_options
    from lt3d.eval.compare import compare
    from lt3d.files import atomic_output_dir, check_report_folder
    from lt3d.plotting import PlotStyle
    from lt3d.tables.gt_dir import read_gt_dir

    PlotStyle(plot_format.value, dpi)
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
    check_report_folder(output, overwrite)
    gt_dir = read_gt_dir(gt)
    tables = [read_boxes3d(p, dictionary_strings=True) for p in pred]
    result = compare(gt_dir.gt, *tables, protocol=protocol.value if protocol else None,
                     names=name_list,
                     frames=gt_dir.frames, bike_racks=gt_dir.bike_racks, bootstrap=bootstrap, seed=seed, ci=ci,
                     allow_missing_samples=allow_missing_samples, allow_train_overlap=allow_train_overlap,
                     progress=None if quiet else (lambda msg: typer.echo(f"compare: {msg}", err=True)))
    with atomic_output_dir(output) as tmp:
        written = result.write(tmp, plots=not no_plots, plot_format=plot_format.value, dpi=dpi)
    if not quiet:
        typer.echo(result.markdown())
        for where, note in result.summary["bootstrap"]["notes"].items():
            typer.echo(f"note ({where}): {note}")
    typer.echo(f"wrote {len(written)} files to {output}")

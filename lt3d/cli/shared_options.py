"""Options several commands share: the protocol, which figures, their file format and dpi; --overwrite."""

from enum import Enum
from typing import Annotated

import typer


class Protocol(str, Enum):
    """The evaluation protocols (eval, compare, sweep, calibrate)."""

    nuscenes = "nuscenes"
    nuscenes_lt3d = "nuscenes-lt3d"
    av2_lt3d = "av2-lt3d"


class PlotSet(str, Enum):
    none = "none"
    summary = "summary"
    all = "all"


class PlotFormat(str, Enum):
    png = "png"
    pdf = "pdf"
    svg = "svg"


PlotsOpt = Annotated[
    PlotSet,
    typer.Option(
        "--plots",
        help="Figures to write: summary (AP per class and group, confusion, AP vs distance), all (adds "
        "the per-class PR and TP-error curves) or none.",
    ),
]
NoPlotsOpt = Annotated[bool, typer.Option("--no-plots", help="Same as --plots none.")]
PlotFormatOpt = Annotated[PlotFormat, typer.Option("--plot-format", help="Figure file format.")]
DpiOpt = Annotated[int, typer.Option("--dpi", help="Figure resolution (dots per inch, 50-1200).")]


def plot_set(plots: PlotSet, no_plots: bool) -> str:
    return "none" if no_plots else plots.value


OverwriteOpt = Annotated[
    bool,
    typer.Option(
        "--overwrite", help="Replace an output that already exists (by default an existing output is refused)."
    ),
]


BootstrapOpt = Annotated[
    int,
    typer.Option(
        "--bootstrap",
        help="Scene-bootstrap replicates (0: none): percentile intervals of mAP, NDS, every group and "
        "class, resampling whole scenes with replacement.",
    ),
]
BootstrapSeedOpt = Annotated[int, typer.Option("--seed", help="Random seed of the scene draws.")]
CiOpt = Annotated[float, typer.Option("--ci", help="Confidence level of the intervals.")]

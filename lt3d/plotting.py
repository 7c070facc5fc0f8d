"""Figures fit for a paper: one place for the output format, the resolution, the legend placement
and the atomic save that every plot of the package uses (matplotlib's Agg backend, no display).

matplotlib is imported when a figure is made, never at a command's start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError

PLOT_FORMATS = ("png", "pdf", "svg")


@dataclass(frozen=True)
class PlotStyle:
    """``format``: png, pdf or svg; ``dpi``: raster resolution (png; also the raster parts of pdf)."""

    format: str = "png"
    dpi: int = 150

    def __post_init__(self) -> None:
        if self.format not in PLOT_FORMATS:
            raise LT3DError(f"plot format must be one of {', '.join(PLOT_FORMATS)}, not {self.format!r}")
        if not isinstance(self.dpi, int) or not 50 <= self.dpi <= 1200:
            raise LT3DError(f"plot dpi must be an integer in [50, 1200], not {self.dpi!r}")


DEFAULT_STYLE = PlotStyle()


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def legend_outside(ax: Any, **kwargs: Any) -> None:
    """The legend right of the axes, never over the data (none where nothing is labelled)."""
    if not ax.get_legend_handles_labels()[0] and "handles" not in kwargs:
        return
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8, frameon=False, **kwargs)


def save_figure(
    fig: Any, path: str | Path, style: PlotStyle = DEFAULT_STYLE, written: list[Path] | None = None
) -> Path:
    """Save ``fig`` atomically as ``path`` with the style's extension, close it, and return (and
    append to ``written``) the path.
    """
    from lt3d.files import atomic_write_bytes

    path = Path(path).with_suffix(f".{style.format}")
    atomic_write_bytes(path, lambda tmp: fig.savefig(tmp, dpi=style.dpi, format=style.format, bbox_inches="tight"))
    pyplot().close(fig)
    if written is not None:
        written.append(path)
    return path

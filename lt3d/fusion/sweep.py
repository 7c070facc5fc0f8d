"""Radius sweeps of the filter: nearest RGB distances once, one threshold per radius, evaluations
in parallel worker processes.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from lt3d.errors import LT3DError
from lt3d.eval.config import EvalConfig, as_config
from lt3d.eval.evaluate import class_and_group_aps
from lt3d.eval.inputs import EvalInputs, prepare_inputs
from lt3d.fusion.filter import Filter
from lt3d.parallel import fork_pool
from lt3d.plotting import DEFAULT_STYLE, PlotStyle, legend_outside, pyplot, save_figure
from lt3d.tables.gt_dir import GTDir, as_gt_dir
from lt3d.tables.schema import TableKind
from lt3d.tables.table import Table, require_table

# Inputs shared with forked workers (copy-on-write), set by ``sweep_radii`` before the pool starts.
_STATE: dict[str, Any] = {}


# A class's own radius is chosen only on at least this many evaluated GT boxes.
MIN_GT_FOR_CHOICE = 10


@dataclass(frozen=True)
class SweepResult:
    """One row per setting: radius None is the unfiltered baseline.

    Attributes:
        radii: settings evaluated, baseline first.
        groups: per setting, group -> LCA0 mAP (Many/Medium/Few/All).
        class_ap: per setting, class -> LCA0 AP.
        kept: per setting, LiDAR boxes kept.
        title: what was swept (detectors, split), shown on the plot.
    """

    radii: tuple[float | None, ...]
    groups: tuple[dict[str, float], ...]
    class_ap: tuple[dict[str, float], ...]
    kept: tuple[int, ...]
    title: str = ""
    num_gt: dict[str, int] | None = None  # evaluated GT boxes per class (the choice's support)
    filtered: tuple[str, ...] | None = None  # the classes the swept filter thins (None: all)

    def best_radius_choice(self) -> dict[str, str]:
        """Class -> why it gets what it gets, in words: "4 m" (its best radius), "unfiltered" (no
        radius beats no filter), "passthrough" (the filter does not thin this class), "no GT"
        (nothing to score it on), or "too few GT (n < 10)" (a choice on fewer boxes is noise, so
        none is made).
        """
        out = {}
        for cls, radius in self.best_radius_per_class_m.items():
            n = (self.num_gt or {}).get(cls)
            if self.filtered is not None and cls not in self.filtered:
                out[cls] = "passthrough"
            elif n == 0:
                out[cls] = "no GT"
            elif n is not None and n < MIN_GT_FOR_CHOICE:
                out[cls] = f"too few GT ({n} < {MIN_GT_FOR_CHOICE})"
            else:
                out[cls] = "unfiltered" if radius is None else f"{radius:g} m"
        return out

    @property
    def best_radius_m(self) -> float | None:
        """The radius with the highest All mAP (None: no filter is best)."""
        return self.radii[int(np.argmax([g["All"] for g in self.groups]))]

    @property
    def best_radius_per_class_m(self) -> dict[str, float | None]:
        """Class -> its best radius by LCA0 AP (None: best unfiltered)."""
        return {cls: self.radii[int(np.argmax([ap[cls] for ap in self.class_ap]))] for cls in self.class_ap[0]}

    def best_radius_config(self, base: Filter) -> dict[str, Any]:
        """A filter config using each class's best radius; classes best unfiltered, without enough
        GT to choose on (``best_radius_choice``) or outside the base filter pass through.
        """
        best = self.best_radius_per_class_m
        counts = self.num_gt or {}
        filtered = [
            c
            for c, r in best.items()
            if r is not None
            and (base.classes is None or c in base.classes)
            and counts.get(c, MIN_GT_FOR_CHOICE) >= MIN_GT_FOR_CHOICE
        ]
        return {"radius_per_class_m": {c: best[c] for c in filtered}, "classes": filtered}

    def __repr__(self) -> str:
        best = self.best_radius_m
        tried = ", ".join(f"{r:g}" for r in self.radii if r is not None)
        gain = self.groups[self.radii.index(best)]["All"] - self.groups[0]["All"]
        return (
            f"SweepResult({self.title + ': ' if self.title else ''}radii {tried} m; best "
            f"{'no filter' if best is None else f'{best:g} m'} (All mAP {self.groups[0]['All']:.3f} -> "
            f"{self.groups[0]['All'] + gain:.3f}))"
        )

    def table(self, to: str = "arrow") -> Any:
        """One row per setting: ``radius_m`` (null: no filter), ``kept``, ``mAP_<group>`` and
        ``AP_<class>`` at LCA 0. ``to``: "arrow", "pandas" or "polars".
        """
        import pyarrow as pa

        from lt3d.tables.arrow import as_frame

        cols: dict[str, Any] = {"radius_m": pa.array(self.radii, pa.float64()), "kept": list(self.kept)}
        cols.update({f"mAP_{g}": [row[g] for row in self.groups] for g in self.groups[0]})
        cols.update({f"AP_{c}": [row[c] for row in self.class_ap] for c in self.class_ap[0]})
        return as_frame(pa.table(cols), to)

    def csv(self) -> str:
        """``table()`` as CSV (radius ``none`` for the baseline), what ``lt3d-fuse sweep`` writes."""
        classes, groups = list(self.class_ap[0]), list(self.groups[0])
        lines = [",".join(["radius_m", "kept", *[f"mAP_{g}" for g in groups], *[f"AP_{c}" for c in classes]])]
        for radius, g, ap, kept in zip(self.radii, self.groups, self.class_ap, self.kept):
            name = "none" if radius is None else f"{radius:g}"
            lines.append(
                ",".join([name, str(kept), *[f"{g[k]:.6f}" for k in groups], *[f"{ap[c]:.6f}" for c in classes]])
            )
        return "\n".join(lines) + "\n"

    def plot(self, path: str | Path, *, plot_format: str = "png", dpi: int = 150) -> Path:
        """MAP per group against the radius (log axis, a tick at each radius tried), the unfiltered
        baseline dotted, the chosen radius marked, as ``plot_format`` (png, pdf or svg) at
        ``dpi``; returns the written path.
        """
        return plot_sweep(self, path, PlotStyle(plot_format, dpi))

    def write(
        self, out_dir: str | Path, base: Filter | None = None, *, plot_format: str = "png", dpi: int = 150
    ) -> list[Path]:
        """What ``lt3d-fuse sweep`` writes into ``out_dir``: sweep.csv, sweep.json, best_radii.json
        (for ``--radius-per-class``) and the plot (``plot_format`` at ``dpi``), atomically as one
        folder; returns the paths.
        """
        from lt3d.files import atomic_output_dir, write_text

        style = PlotStyle(plot_format, dpi)  # checked before anything is written

        out = Path(out_dir)
        summary = {
            "radii": list(self.radii),
            "groups": list(self.groups),
            "class_ap": list(self.class_ap),
            "kept": list(self.kept),
            "best_radius_overall": self.best_radius_m,
            "best_radius_per_class": self.best_radius_per_class_m,
            "best_radius_choice": self.best_radius_choice(),
            "num_gt": self.num_gt,
            "title": self.title,
        }
        with atomic_output_dir(out) as tmp:  # the files appear together or not at all
            write_text(tmp / "sweep.csv", self.csv())
            write_text(tmp / "sweep.json", json.dumps(summary, indent=1))
            write_text(tmp / "best_radii.json", json.dumps(self.best_radius_config(base or Filter()), indent=1))
            figure = plot_sweep(self, tmp / "sweep_map", style)
        return [out / "sweep.csv", out / "sweep.json", out / "best_radii.json", out / figure.name]


def _evaluate_setting(index: int) -> tuple[dict[str, Any], dict[str, Any], int]:
    """One setting, from the inputs prepared once: the filter's keep mask (over the LiDAR table's
    rows) selects the prepared predictions, in their ranking order. Equal to evaluating the
    filtered table (tested): the filter only removes rows, so sample order, ranking and ties of
    the kept rows are unchanged.
    """
    lidar: Table = _STATE["lidar"]
    inputs: EvalInputs = _STATE["inputs"]
    radius = _STATE["radii"][index]
    kept = len(lidar)
    if radius is not None:
        stage = replace(_STATE["filter"], radius_m=radius, radius_per_class_m={})
        keep = stage.keep_mask(lidar, _STATE["distance"])
        kept = int(keep.sum())
        inputs = replace(inputs, pred=inputs.pred.subset(keep[inputs.pred.row]))
    class_ap, groups = class_and_group_aps(inputs, _STATE["cfg"])
    return groups, class_ap, kept


DEFAULT_RADII_M = (0.5, 1.0, 2.0, 4.0, 8.0)


def sweep_radii(
    lidar: Table,
    rgb: Table,
    gt: Table | GTDir,
    frames: Table | None = None,
    cfg: str | EvalConfig = "nuscenes-lt3d",
    radii: tuple[float, ...] | list[float] = DEFAULT_RADII_M,
    base: Filter | None = None,
    bike_racks: Table | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    title: str = "",
) -> SweepResult:
    """Evaluate the unfiltered LiDAR table and the filter at each radius.

    Args:
        lidar: Boxes3D predictions of the detector the filter thins out.
        rgb: Boxes3D RGB detections, the filter's evidence.
        gt: Boxes3D ground truth, as for ``evaluate``, or a ``GTDir`` (``read_gt``), which brings
            its frames and bicycle racks along.
        frames: the Frames table of the evaluated samples.
        cfg: a protocol name or an ``EvalConfig``.
        radii: radii in metres (>= 0, finite).
        base: the filter whose radius is swept (classes, class-agnostic, min RGB score);
            default ``Filter()``: every class.
        bike_racks: bicycle racks (nuScenes) for the bike-rack filter.
        workers: forked evaluation processes (default: CPU count).
        progress: called with a line of progress ("evaluated k of n settings").
        title: what was swept, for the plot (e.g. "CenterPoint + FCOS3D, val").

    Nearest same-class RGB distances are computed once (up to the largest radius); each radius is
    then a threshold.
    """
    from lt3d.fusion.filter import check_rgb_is_3d

    check_rgb_is_3d(rgb, "sweep_radii")
    truth = as_gt_dir(gt, "sweep_radii", frames=frames, bike_racks=bike_racks)
    gt = cast(Table, truth.gt)  # a Table, or what require_table names
    frames, bike_racks = truth.frames, truth.bike_racks
    for name, value, kind in (
        ("lidar", lidar, TableKind.BOXES3D),
        ("rgb", rgb, TableKind.BOXES3D),
        ("gt", gt, TableKind.BOXES3D),
    ):
        require_table(value, name, "sweep_radii", kind)
    require_table(frames, "frames", "sweep_radii", TableKind.FRAMES, optional=True)
    cfg = as_config(cfg, "sweep_radii")
    try:
        radii = [float(r) for r in radii]
    except (TypeError, ValueError):
        raise LT3DError(f"sweep_radii: radii must be numbers in metres, got {radii!r}") from None
    if not radii or not all(np.isfinite(r) and r >= 0 for r in radii):
        raise LT3DError(f"sweep_radii: radii must be one or more finite radii >= 0 m, got {radii}")
    if base is not None and not isinstance(base, Filter):
        raise LT3DError(f"sweep_radii: base must be a Filter, not a {type(base).__name__}")
    base = base or Filter()
    base.check_class_names(lidar.taxonomy)
    settings: list[float | None] = [None, *sorted(float(r) for r in radii)]
    distance = base.nearest_rgb_distance(lidar, rgb, max(radii) if radii else 0.0)
    # The GT checks, range and point filters and arrays are the same for every setting: once.
    inputs = prepare_inputs(gt, lidar, cfg, frames, bike_racks)
    _STATE.update(lidar=lidar, radii=settings, filter=base, distance=distance, inputs=inputs, cfg=cfg)
    workers = max(1, min(workers or os.cpu_count() or 1, len(settings) - 1))
    results = []

    def done(result: tuple[dict[str, Any], dict[str, Any], int]) -> None:
        results.append(result)
        if progress:
            progress(f"evaluated {len(results)} of {len(settings)} settings")

    try:
        # The baseline in this process first: where the case is large enough for the numba
        # matcher, numba starts here once and the forked workers inherit it started.
        done(_evaluate_setting(0))
        if workers == 1 or "fork" not in mp.get_all_start_methods():
            for i in range(1, len(settings)):
                done(_evaluate_setting(i))
        else:
            with fork_pool(workers) as pool:
                for res in pool.imap(_evaluate_setting, range(1, len(settings))):
                    done(res)
    finally:
        _STATE.clear()
    npos = np.bincount(inputs.gt.label, minlength=len(cfg.class_names))
    return SweepResult(
        radii=tuple(settings),
        groups=tuple(r[0] for r in results),
        class_ap=tuple(r[1] for r in results),
        kept=tuple(r[2] for r in results),
        title=title,
        num_gt={c: int(npos[i]) for i, c in enumerate(cfg.class_names)},
        filtered=tuple(base.classes) if base.classes is not None else None,
    )


def plot_sweep(result: SweepResult, path: str | Path, style: PlotStyle = DEFAULT_STYLE) -> Path:
    """``SweepResult.plot``: the figure at ``path`` (its extension set by ``style``)."""
    from matplotlib.ticker import FixedLocator, NullLocator

    plt = pyplot()
    radii = [r for r in result.radii if r is not None]
    best = result.best_radius_m
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for gi, group in enumerate(result.groups[0]):
        values = [g[group] for r, g in zip(result.radii, result.groups) if r is not None]
        ax.plot(radii, values, marker="o", color=f"C{gi}", label=group)
        ax.axhline(result.groups[0][group], color=f"C{gi}", linestyle=":", linewidth=1)
    if min(radii, default=0) > 0:
        ax.set_xscale("log")
    # One labelled tick per radius tried, no log-scale minor labels piling up between them.
    ax.xaxis.set_major_locator(FixedLocator(radii))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticks(radii, [f"{r:g}" for r in radii])
    if best is not None:
        ax.axvline(best, color="0.3", linestyle="--", linewidth=1, label=f"chosen: {best:g} m (best All)")
    else:
        ax.plot([], [], " ", label="chosen: no filter")
    ax.plot([], [], color="0.4", linestyle=":", label="no filter (baseline)")
    title = "Filter radius sweep" + (f": {result.title}" if result.title else "")
    ax.set(xlabel="filter radius (m)", ylabel="mAP (LCA 0)", title=title)
    legend_outside(ax)
    return save_figure(fig, path, style)

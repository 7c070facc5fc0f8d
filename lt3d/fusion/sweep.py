"""Radius sweeps of the filter: nearest RGB distances once, one threshold per radius, evaluations
in parallel worker processes."""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import dataclass, replace

import numpy as np

from lt3d.eval.config import EvalConfig
from lt3d.eval.evaluate import class_and_group_aps
from lt3d.eval.inputs import EvalInputs, prepare_inputs
from lt3d.fusion.filter import Filter
from lt3d.tables.table import Table
from lt3d.parallel import fork_pool

# Inputs shared with forked workers (copy-on-write), set by ``sweep_radii`` before the pool starts.
_STATE: dict = {}


@dataclass(frozen=True)
class SweepResult:
    """One row per setting: radius None is the unfiltered baseline.

    Attributes:
        radii: settings evaluated, baseline first.
        groups: per setting, group -> LCA0 mAP (Many/Medium/Few/All).
        class_ap: per setting, class -> LCA0 AP.
        kept: per setting, LiDAR boxes kept.
    """

    radii: tuple[float | None, ...]
    groups: tuple[dict[str, float], ...]
    class_ap: tuple[dict[str, float], ...]
    kept: tuple[int, ...]

    def best_overall(self) -> float | None:
        return self.radii[int(np.argmax([g["All"] for g in self.groups]))]

    def best_per_class(self) -> dict[str, float | None]:
        out = {}
        for cls in self.class_ap[0]:
            out[cls] = self.radii[int(np.argmax([ap[cls] for ap in self.class_ap]))]
        return out

    def best_radius_config(self, base: Filter) -> dict:
        """A filter config using each class's best radius; classes best unfiltered pass through."""
        best = self.best_per_class()
        filtered = [c for c, r in best.items() if r is not None and (base.classes is None or c in base.classes)]
        return {"radius_per_class_m": {c: best[c] for c in filtered}, "classes": filtered}


def _evaluate_setting(index: int) -> tuple[dict, dict, int]:
    """One setting, from the inputs prepared once: the filter's keep mask (over the LiDAR table's
    rows) selects the prepared predictions, in their ranking order. Equal to evaluating the
    filtered table (tested): the filter only removes rows, so sample order, ranking and ties of
    the kept rows are unchanged."""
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


def sweep_radii(lidar: Table, rgb: Table, gt: Table, frames: Table | None, cfg: EvalConfig, radii: list[float],
                base: Filter | None = None, bike_racks: Table | None = None, workers: int | None = None,
                progress=None) -> SweepResult:
    """Evaluate the unfiltered LiDAR table and the filter at each radius.

    Nearest same-class RGB distances are computed once (up to the largest radius); each radius is
    then a threshold. Evaluations run in ``workers`` forked processes (default: CPU count).
    """
    base = base or Filter()
    base.check_class_names(lidar.taxonomy)
    settings: list[float | None] = [None, *sorted(float(r) for r in radii)]
    distance = base.nearest_rgb_distance(lidar, rgb, max(radii) if radii else 0.0)
    # The GT checks, range and point filters and arrays are the same for every setting: once.
    inputs = prepare_inputs(gt, lidar, cfg, frames, bike_racks)
    _STATE.update(lidar=lidar, radii=settings, filter=base, distance=distance, inputs=inputs, cfg=cfg)
    workers = max(1, min(workers or os.cpu_count() or 1, len(settings) - 1))
    results = []

    def done(result) -> None:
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
    return SweepResult(radii=tuple(settings), groups=tuple(r[0] for r in results),
                       class_ap=tuple(r[1] for r in results), kept=tuple(r[2] for r in results))


def sweep_csv(result: SweepResult) -> str:
    classes = list(result.class_ap[0])
    groups = list(result.groups[0])
    lines = [",".join(["radius_m", "kept", *[f"mAP_{g}" for g in groups], *[f"AP_{c}" for c in classes]])]
    for radius, g, ap, kept in zip(result.radii, result.groups, result.class_ap, result.kept):
        name = "none" if radius is None else f"{radius:g}"
        lines.append(",".join([name, str(kept), *[f"{g[k]:.6f}" for k in groups], *[f"{ap[c]:.6f}" for c in classes]]))
    return "\n".join(lines) + "\n"


def plot_sweep(result: SweepResult, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lt3d.tables.io import atomic_write_bytes

    radii = [r for r in result.radii if r is not None]
    fig, ax = plt.subplots(figsize=(7, 4))
    for gi, group in enumerate(result.groups[0]):
        values = [g[group] for r, g in zip(result.radii, result.groups) if r is not None]
        ax.plot(radii, values, marker="o", color=f"C{gi}", label=group)
        ax.axhline(result.groups[0][group], color=f"C{gi}", linestyle=":", linewidth=1)
    ax.set_xscale("log")
    ax.set(xlabel="filter radius (m), dotted: no filter", ylabel="mAP (LCA=0)", title="multimodal filter radius sweep")
    ax.legend(fontsize=8)
    atomic_write_bytes(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png", bbox_inches="tight"))
    plt.close(fig)

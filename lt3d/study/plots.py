"""The study's figures: confusion within superclasses (CenterPoint + hierarchy beside FCOS3D), AP
against distance, and the mean ± sd bars over seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lt3d.study.definition import GROUPS, REPORT


def write_plots(out: Path, reports: dict[str, dict[str, Any]]) -> None:
    """Within-superclass confusion of CenterPoint and FCOS3D side by side; AP vs distance."""
    import numpy as np

    from lt3d.files import atomic_write_bytes
    from lt3d.plotting import pyplot

    plt = pyplot()

    pair = {"CenterPoint + hierarchy": reports["CenterPoint + hierarchy"], "FCOS3D": reports["FCOS3D"]}
    supers = list(next(iter(pair.values()))["lt3d"]["confusion"])
    fig, axes = plt.subplots(len(supers), 2, figsize=(11, 4.2 * len(supers)), squeeze=False)
    for col, (name, summary) in enumerate(pair.items()):
        for row, sup in enumerate(supers):
            conf = summary["lt3d"]["confusion"][sup]
            matrix = np.array(conf["matrix"], dtype=float)
            ax = axes[row, col]
            ax.imshow(np.nan_to_num(matrix, nan=0.0), vmin=0, vmax=1, cmap="viridis")
            ax.set_xticks(range(len(conf["classes"])), conf["classes"], rotation=60, fontsize=7, ha="right")
            ax.set_yticks(range(len(conf["classes"])), conf["classes"], fontsize=7)
            ax.set(title=f"{name}: {sup}", xlabel="matched GT class", ylabel="predicted class")
            for i in range(matrix.shape[0]):
                for j in range(matrix.shape[1]):
                    if np.isfinite(matrix[i, j]):
                        ax.text(
                            j,
                            i,
                            f"{matrix[i, j]:.2f}",
                            ha="center",
                            va="center",
                            fontsize=6,
                            color="white" if matrix[i, j] < 0.6 else "black",
                        )
    fig.tight_layout()
    atomic_write_bytes(out / "confusion_centerpoint_vs_fcos3d.png", lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, summary in pair.items():
        bins = summary["lt3d"]["per_range_mean_ap"]
        ax.plot(range(len(bins)), [100 * v for v in bins.values()], marker="o", label=name)
        ax.set_xticks(range(len(bins)), list(bins), fontsize=8)
    ax.set(xlabel="distance to the ego (m)", ylabel="mAP % (LCA 0, nuscenes-lt3d)", title=f"AP vs distance, {REPORT}")
    ax.legend()
    atomic_write_bytes(
        out / "ap_vs_distance.png", lambda tmp: fig.savefig(tmp, dpi=90, format="png", bbox_inches="tight")
    )
    plt.close(fig)


def seed_bars(
    out: Path,
    rows: dict[str, list[tuple[float, float]]],
    seeds: list[int],
    intervals: dict[str, list[tuple[float, float]]] | None = None,
) -> None:
    """table.png: each method's mAP % at LCA 0 per group, bars at the mean, a thick whisker ± 1 sd
    over the seeds and, with ``intervals`` (method -> per group (lo, hi) in %, the scene-bootstrap
    interval of the seed mean), a thin capped whisker from lo to hi.
    """
    import numpy as np

    from lt3d.plotting import PlotStyle, pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(11, 4.5))
    width = 0.8 / len(GROUPS)
    x = np.arange(len(rows))
    for j, group in enumerate(GROUPS):
        means = np.nan_to_num(np.array([r[j][0] for r in rows.values()]))
        sds = np.nan_to_num(np.array([r[j][1] for r in rows.values()]))
        at = x + (j - (len(GROUPS) - 1) / 2) * width
        ax.bar(at, means, width, label=group)
        if intervals is None:
            ax.errorbar(at, means, yerr=sds, fmt="none", ecolor="black", capsize=2, lw=1)
            continue
        lo = np.nan_to_num(np.array([intervals[m][j][0] for m in rows]))
        hi = np.nan_to_num(np.array([intervals[m][j][1] for m in rows]))
        span = np.stack([np.maximum(means - lo, 0), np.maximum(hi - means, 0)])
        ax.errorbar(at, means, yerr=sds, fmt="none", ecolor="0.25", lw=3.5, alpha=0.7)
        ax.errorbar(at, means, yerr=span, fmt="none", ecolor="black", capsize=2, lw=0.8)
    ax.set_xticks(x, list(rows), rotation=30, ha="right", fontsize=7)
    spread = "whiskers ± 1 sd"
    if intervals is not None:
        spread = "thick: ± 1 sd over seeds, thin: 95 % scene-bootstrap interval"
    ax.set(
        ylabel="mAP % (LCA 0)",
        title=f"the study on {REPORT}: mean over seeds {', '.join(map(str, seeds))} ({spread})",
    )
    ax.legend(fontsize=8)
    save_figure(fig, out / "table.png", PlotStyle(dpi=90))  # the study's other figures' resolution

"""The figures of an ``EvalReport`` (``lt3d.plotting``: png/pdf/svg, legends outside the data)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np

from lt3d.eval.config import TP_METRICS, EvalConfig
from lt3d.eval.metrics import CONFUSION_THRESHOLD_M
from lt3d.eval.numbers import format_ap
from lt3d.plotting import DEFAULT_STYLE, PlotStyle, legend_outside, pyplot, save_figure


class ReportView(Protocol):
    """What the plots read of an ``lt3d.eval.report.EvalReport`` (named here, not imported: the
    report's ``plot`` method calls these functions).
    """

    @property
    def summary(self) -> dict[str, Any]: ...

    @property
    def details(self) -> dict[str, Any]: ...

    @property
    def mean_ap(self) -> float: ...


_TP_UNITS = {"trans_err": "m", "scale_err": "1-IoU", "orient_err": "rad", "vel_err": "m/s", "attr_err": "1-acc"}


def _title(cfg: EvalConfig, text: str) -> str:
    """Plot titles name the protocol; "LCA=0" only where the protocol has other levels to tell apart."""
    level = " LCA=0" if len(cfg.lca_levels) > 1 else ""
    return f"{text} ({cfg.name}{level})"


def _no_gt_note(ax: Any, report: ReportView, cls: str) -> bool:
    """A note instead of an empty panel for a class without GT in the evaluated split."""
    if report.summary["lt3d"]["num_gt"].get(cls, 0) > 0:
        return False
    n_pred = report.summary["lt3d"]["num_pred"].get(cls, 0)
    ax.text(
        0.5,
        0.5,
        f"no {cls} GT in the evaluated split\n({n_pred} predictions, all false positives)",
        ha="center",
        va="center",
        fontsize=9,
        transform=ax.transAxes,
    )
    return True


def plot_pr_curves(
    report: ReportView, cfg: EvalConfig, out: Path, written: list[Path], style: PlotStyle = DEFAULT_STYLE
) -> None:
    plt = pyplot()
    for cls in cfg.class_names:
        fig, ax = plt.subplots(figsize=(5, 4))
        if not _no_gt_note(ax, report, cls):
            for th in cfg.dist_ths_m:
                md = report.details[f"{cls}:{th}"]
                ap = report.summary["label_aps"][cls][str(float(th))]
                ax.plot(md.recall, md.precision, label=f"{th:g} m: AP {ap:.3f}")
            # As the devkit draws them: AP integrates only above min_recall and precision above
            # min_precision.
            ax.axvline(cfg.min_recall, linestyle="--", color=(0, 0, 0, 0.3))
            ax.axhline(cfg.min_precision, linestyle="--", color=(0, 0, 0, 0.3))
            legend_outside(ax)
        ax.set(xlim=(0, 1), ylim=(0, 1.02), xlabel="recall", ylabel="precision", title=_title(cfg, cls))
        save_figure(fig, out / f"{cls}_pr", style, written)


def plot_tp_curves(
    report: ReportView, cfg: EvalConfig, out: Path, written: list[Path], style: PlotStyle = DEFAULT_STYLE
) -> None:
    plt = pyplot()
    for cls in cfg.class_names:
        md = report.details[f"{cls}:{cfg.dist_th_tp_m}"]
        last = md.max_recall_ind
        fig, ax = plt.subplots(figsize=(5, 4))
        top = 1.5
        if not _no_gt_note(ax, report, cls):
            for metric in TP_METRICS:
                err = report.summary["label_tp_errors"][cls][metric]
                if err is None or not np.isfinite(err):
                    continue
                curve = np.asarray(getattr(md, metric)[1 : last + 1], dtype=np.float64)
                ax.plot(md.recall[1 : last + 1], curve, label=f"{metric} ({_TP_UNITS[metric]}): {err:.3f}")
                if np.isfinite(curve).any():
                    top = max(top, 1.05 * float(np.nanmax(curve)))  # show errors above 1.5 (e.g. AOE up to pi)
            ax.axvline(cfg.min_recall, linestyle="--", color=(0, 0, 0, 0.3))
            if ax.get_legend_handles_labels()[0]:
                legend_outside(ax)
        ax.set(
            xlim=(0, 1),
            ylim=(0, top),
            xlabel="recall",
            ylabel="error",
            title=_title(cfg, f"{cls}: TP errors at {cfg.dist_th_tp_m:g} m"),
        )
        save_figure(fig, out / f"{cls}_tp", style, written)


def plot_ap_bars(
    report: ReportView, cfg: EvalConfig, out: Path, written: list[Path], style: PlotStyle = DEFAULT_STYLE
) -> None:
    """AP per class at every LCA level, classes ordered and shaded by Many/Medium/Few."""
    plt = pyplot()
    tax = cfg.taxonomy
    lt3d = report.summary["lt3d"]
    order = [c for g in tax.groups.values() for c in g] or list(tax.classes)
    order += [c for c in tax.classes if c not in order]
    x = np.arange(len(order))
    width = 0.8 / len(cfg.lca_levels)
    fig, ax = plt.subplots(figsize=(max(8, len(order) * 0.55), 4.5))
    boot = report.summary.get("bootstrap")
    for i, level in enumerate(cfg.lca_levels):
        aps = [np.mean(list(lt3d["lca_aps"][str(level)][c].values())) for c in order]
        offset = x + (i - (len(cfg.lca_levels) - 1) / 2) * width
        ax.bar(offset, aps, width, label=f"LCA={level}")
        if boot is not None:  # the scene bootstrap's interval of each class
            scope = boot if level == 0 else boot["lca"][str(level)]
            lo = [scope["classes"][c]["lo"] for c in order]
            hi = [scope["classes"][c]["hi"] for c in order]
            err = np.clip([np.subtract(aps, lo), np.subtract(hi, aps)], 0, None)
            ax.errorbar(offset, aps, yerr=np.nan_to_num(err), fmt="none", ecolor="0.2", elinewidth=0.8, capsize=1.5)
    start = 0
    for gi, (group, members) in enumerate(tax.groups.items()):
        n = len(members)
        ax.axvspan(start - 0.5, start + n - 0.5, color=f"C{gi + 4}", alpha=0.08)
        mean0, counted = lt3d["groups"][group]["0"], lt3d["group_classes"][group]
        label = f"{group}: {format_ap(mean0)}"
        if boot is not None:
            band = boot["groups"][group]
            label += f" [{format_ap(band['lo'])}, {format_ap(band['hi'])}]"
            if np.isfinite(mean0):  # the group mean at LCA 0 and its interval across the group's slots
                ax.hlines(mean0, start - 0.45, start + n - 0.55, colors=f"C{gi + 4}", linewidths=1.2)
                ax.fill_between(
                    [start - 0.45, start + n - 0.55],
                    band["lo"],
                    band["hi"],
                    color=f"C{gi + 4}",
                    alpha=0.18,
                    linewidth=0,
                )
        ax.text(
            start + n / 2 - 0.5,
            1.01,
            f"{label} ({counted['averaged']}/{counted['classes']} with GT)",
            ha="center",
            fontsize=8,
        )
        start += n
    for xi, cls in enumerate(order):  # an empty slot says why: nothing to score, not AP 0
        if lt3d["num_gt"].get(cls, 0) == 0:
            ax.text(xi, 0.02, "no GT", rotation=90, ha="center", va="bottom", fontsize=7, color="0.35")
    ax.set_xticks(x, order, rotation=60, ha="right", fontsize=8)
    title = (
        f"AP per class; mAP {report.mean_ap:.3f} over all {len(order)} classes (no GT: 0), groups over those with GT"
    )
    if boot is not None:
        title += (
            f" [{boot['mean_ap']['lo']:.3f}, {boot['mean_ap']['hi']:.3f}]; {boot['level']:.0%} scene-bootstrap "
            f"intervals ({boot['replicates']} draws of {boot['num_scenes']} scenes)"
        )
    ax.set(ylim=(0, 1.08), ylabel="AP (mean over thresholds)", title=_title(cfg, title))
    legend_outside(ax)
    save_figure(fig, out / "ap_by_class", style, written)


def plot_confusion(report: ReportView, out: Path, written: list[Path], style: PlotStyle = DEFAULT_STYLE) -> None:
    """Per coarse class: the share of each predicted class's matched boxes per GT class, with the
    count in each cell; a predicted class with no match at all is hatched "no matches" (not 0).
    """
    plt = pyplot()
    for coarse, block in report.summary["lt3d"].get("confusion", {}).items():
        matrix = np.array(block["matrix"], dtype=float)
        names = block["classes"]
        counts = np.array(block.get("counts", np.zeros_like(matrix)), dtype=int)
        matched = block.get("matched", counts.sum(axis=1).tolist())
        n = len(names)
        fig, ax = plt.subplots(figsize=(2.2 + 0.8 * n, 1.2 + 0.65 * n))
        im = ax.imshow(np.ma.masked_invalid(matrix), vmin=0, vmax=1, cmap="viridis")
        for i in range(n):
            if not np.isfinite(matrix[i]).any():
                ax.add_patch(plt.Rectangle((-0.5, i - 0.5), n, 1, facecolor="0.92", edgecolor="0.6", hatch="//"))
                ax.text((n - 1) / 2, i, "no matches", ha="center", va="center", fontsize=8, color="0.3")
                continue
            for j in range(n):
                value = matrix[i, j]
                ax.text(
                    j,
                    i,
                    f"{value:.2f}\n({counts[i, j]})",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if value < 0.6 else "black",
                )
        ax.set_xticks(range(n), names, rotation=45, ha="right", fontsize=8)
        ax.set_yticks(range(n), [f"{c} ({k})" for c, k in zip(names, matched)], fontsize=8)
        ax.set(
            xlabel="matched GT class",
            ylabel="predicted class (matched boxes)",
            title=f"{coarse}: confusion within {CONFUSION_THRESHOLD_M:g} m",
        )
        fig.colorbar(im, ax=ax, fraction=0.046, label="share of the row's matches")
        save_figure(fig, out / f"confusion_{coarse}", style, written)


def plot_ap_vs_distance(
    report: ReportView, cfg: EvalConfig, out: Path, written: list[Path], style: PlotStyle = DEFAULT_STYLE
) -> None:
    per_range = report.summary["lt3d"].get("per_range")
    if not per_range:
        return
    plt = pyplot()
    bins = list(per_range)
    fig, ax = plt.subplots(figsize=(7, 4))
    for group, members in [*cfg.taxonomy.groups.items(), ("All", cfg.class_names)]:
        ax.plot(bins, [np.mean([per_range[b][c] for c in members]) for b in bins], marker="o", label=group)
    ax.set(xlabel="ego distance bin (m)", ylabel="mAP", ylim=(0, 1), title=_title(cfg, "AP vs distance"))
    legend_outside(ax)
    save_figure(fig, out / "ap_vs_distance", style, written)


def plot_reliability(
    report: ReportView, cfg: EvalConfig, out: Path, written: list[Path], style: PlotStyle = DEFAULT_STYLE
) -> None:
    """Reliability diagram per group: share of true positives (at the TP-error threshold) against
    the mean score in each score bin, the diagonal, each bin's count and the group's ECE.
    """
    block = report.summary["lt3d"].get("calibration")
    if block is None:
        return
    plt = pyplot()
    groups = block["groups"]
    fig, axes = plt.subplots(1, len(groups), figsize=(3.2 * len(groups), 3.4), squeeze=False, sharey=True)
    width = 1.0 / block["bins"]
    centres = (np.arange(block["bins"]) + 0.5) * width
    for ax, (group, r) in zip(axes[0], groups.items()):
        accuracy = np.nan_to_num(np.asarray(r["accuracy"], dtype=float))
        ax.bar(centres, accuracy, width * 0.9, color="C0", label="share TP")
        ax.plot([0, 1], [0, 1], "--", color="0.4", linewidth=0.8, label="calibrated")
        for x, n in zip(centres, r["count"]):
            if n:
                ax.text(x, 0.02, str(n), rotation=90, ha="center", va="bottom", fontsize=6, color="white")
        ece = "n/a" if r["ece"] != r["ece"] else f"{r['ece']:.3f}"
        ax.set(xlim=(0, 1), ylim=(0, 1), xlabel="score", title=f"{group}: ECE {ece} ({r['num_pred']} det.)")
    axes[0][0].set_ylabel(f"share of TPs (match within {block['threshold_m']:g} m)")
    legend_outside(axes[0][-1])
    fig.suptitle(_title(cfg, "score calibration"), fontsize=9)
    save_figure(fig, out / "reliability", style, written)


def write_plots(
    report: ReportView,
    cfg: EvalConfig,
    out_dir: str | Path,
    per_class: bool = True,
    *,
    plot_format: str = "png",
    dpi: int = 150,
) -> list[Path]:
    """The plots into ``out_dir``; returns the written paths. ``per_class=False`` leaves out the
    per-class PR and TP-error curves (two figures per class, most of the cost) and keeps the
    summary set: AP per class and group, confusion, AP vs distance, the reliability diagram.
    """
    out = Path(out_dir)
    style = PlotStyle(plot_format, dpi)
    written: list[Path] = []
    if per_class:
        plot_pr_curves(report, cfg, out, written, style)
        plot_tp_curves(report, cfg, out, written, style)
    plot_ap_bars(report, cfg, out, written, style)
    plot_confusion(report, out, written, style)
    plot_ap_vs_distance(report, cfg, out, written, style)
    plot_reliability(report, cfg, out, written, style)
    return written

"""PNG plots of an ``EvalReport`` (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lt3d.eval.config import TP_METRICS, EvalConfig
from lt3d.eval.report import EvalReport, format_ap

_TP_UNITS = {"trans_err": "m", "scale_err": "1-IoU", "orient_err": "rad", "vel_err": "m/s", "attr_err": "1-acc"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, written: list[Path]) -> None:
    from lt3d.tables.io import atomic_write_bytes

    atomic_write_bytes(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png", bbox_inches="tight"))
    _plt().close(fig)
    written.append(path)


def _title(cfg: EvalConfig, text: str) -> str:
    """Plot titles name the protocol; "LCA=0" only where the protocol has other levels to tell apart."""
    level = " LCA=0" if len(cfg.lca_levels) > 1 else ""
    return f"{text} ({cfg.name}{level})"


def _no_gt_note(ax, report: EvalReport, cls: str) -> bool:
    """A note instead of an empty panel for a class without GT in the evaluated split."""
    if report.summary["lt3d"]["num_gt"].get(cls, 0) > 0:
        return False
    n_pred = report.summary["lt3d"]["num_pred"].get(cls, 0)
    ax.text(0.5, 0.5, f"no {cls} GT in the evaluated split\n({n_pred} predictions, all false positives)",
            ha="center", va="center", fontsize=9, transform=ax.transAxes)
    return True


def plot_pr_curves(report: EvalReport, cfg: EvalConfig, out: Path, written: list[Path]) -> None:
    plt = _plt()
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
            ax.legend(loc="upper right", fontsize=8)
        ax.set(xlim=(0, 1), ylim=(0, 1.02), xlabel="recall", ylabel="precision", title=_title(cfg, cls))
        _save(fig, out / f"{cls}_pr.png", written)


def plot_tp_curves(report: EvalReport, cfg: EvalConfig, out: Path, written: list[Path]) -> None:
    plt = _plt()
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
                curve = np.asarray(getattr(md, metric)[1:last + 1], dtype=np.float64)
                ax.plot(md.recall[1:last + 1], curve, label=f"{metric} ({_TP_UNITS[metric]}): {err:.3f}")
                if np.isfinite(curve).any():
                    top = max(top, 1.05 * float(np.nanmax(curve)))  # show errors above 1.5 (e.g. AOE up to pi)
            ax.axvline(cfg.min_recall, linestyle="--", color=(0, 0, 0, 0.3))
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="upper right", fontsize=7)
        ax.set(xlim=(0, 1), ylim=(0, top), xlabel="recall", ylabel="error",
               title=_title(cfg, f"{cls}: TP errors at {cfg.dist_th_tp_m:g} m"))
        _save(fig, out / f"{cls}_tp.png", written)


def plot_ap_bars(report: EvalReport, cfg: EvalConfig, out: Path, written: list[Path]) -> None:
    """AP per class at every LCA level, classes ordered and shaded by Many/Medium/Few."""
    plt = _plt()
    tax = cfg.taxonomy
    lt3d = report.summary["lt3d"]
    order = [c for g in tax.groups.values() for c in g] or list(tax.classes)
    order += [c for c in tax.classes if c not in order]
    x = np.arange(len(order))
    width = 0.8 / len(cfg.lca_levels)
    fig, ax = plt.subplots(figsize=(max(8, len(order) * 0.55), 4.5))
    for i, level in enumerate(cfg.lca_levels):
        aps = [np.mean(list(lt3d["lca_aps"][str(level)][c].values())) for c in order]
        ax.bar(x + (i - (len(cfg.lca_levels) - 1) / 2) * width, aps, width, label=f"LCA={level}")
    start = 0
    for gi, (group, members) in enumerate(tax.groups.items()):
        n = len(members)
        ax.axvspan(start - 0.5, start + n - 0.5, color=f"C{gi + 4}", alpha=0.08)
        mean0, counted = lt3d["groups"][group]["0"], lt3d["group_classes"][group]
        ax.text(start + n / 2 - 0.5, 1.01, f"{group}: {format_ap(mean0)} ({counted['averaged']}/{counted['classes']} "
                "with GT)", ha="center", fontsize=8)
        start += n
    ax.set_xticks(x, order, rotation=60, ha="right", fontsize=8)
    ax.set(ylim=(0, 1.08), ylabel="AP (mean over thresholds)", title=_title(cfg, f"AP per class, mAP {report.mean_ap:.3f}"))
    ax.legend(fontsize=8, loc="upper right")
    _save(fig, out / "ap_by_class.png", written)


def plot_confusion(report: EvalReport, out: Path, written: list[Path]) -> None:
    plt = _plt()
    for coarse, block in report.summary["lt3d"].get("confusion", {}).items():
        matrix = np.array(block["matrix"], dtype=float)
        names = block["classes"]
        fig, ax = plt.subplots(figsize=(1.0 + 0.7 * len(names), 0.8 + 0.6 * len(names)))
        im = ax.imshow(matrix, vmin=0, vmax=1, cmap="viridis")
        for i in range(len(names)):
            for j in range(len(names)):
                if np.isfinite(matrix[i, j]):
                    ax.text(j, i, f"{matrix[i, j]:.2f}", ha="center", va="center", fontsize=7,
                            color="white" if matrix[i, j] < 0.6 else "black")
        ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=8)
        ax.set_yticks(range(len(names)), names, fontsize=8)
        ax.set(xlabel="matched GT class", ylabel="predicted class", title=f"{coarse}: confusion within 2 m")
        fig.colorbar(im, ax=ax, fraction=0.046)
        _save(fig, out / f"confusion_{coarse}.png", written)


def plot_ap_vs_distance(report: EvalReport, cfg: EvalConfig, out: Path, written: list[Path]) -> None:
    per_range = report.summary["lt3d"].get("per_range")
    if not per_range:
        return
    plt = _plt()
    bins = list(per_range)
    fig, ax = plt.subplots(figsize=(7, 4))
    for group, members in [*cfg.taxonomy.groups.items(), ("All", cfg.class_names)]:
        ax.plot(bins, [np.mean([per_range[b][c] for c in members]) for b in bins], marker="o", label=group)
    ax.set(xlabel="ego distance bin (m)", ylabel="mAP", ylim=(0, 1), title=_title(cfg, "AP vs distance"))
    ax.legend(fontsize=8)
    _save(fig, out / "ap_vs_distance.png", written)


def write_plots(report: EvalReport, cfg: EvalConfig, out_dir: str | Path, per_class: bool = True) -> list[Path]:
    """The plots into ``out_dir``; returns the written paths. ``per_class=False`` leaves out the
    per-class PR and TP-error curves (two figures per class, most of the cost) and keeps the
    summary set: AP per class and group, confusion, AP vs distance."""
    out = Path(out_dir)
    written: list[Path] = []
    if per_class:
        plot_pr_curves(report, cfg, out, written)
        plot_tp_curves(report, cfg, out, written)
    plot_ap_bars(report, cfg, out, written)
    plot_confusion(report, out, written)
    plot_ap_vs_distance(report, cfg, out, written)
    return written

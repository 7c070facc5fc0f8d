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


def plot_pr_curves(report: EvalReport, cfg: EvalConfig, out: Path, written: list[Path]) -> None:
    plt = _plt()
    for cls in cfg.class_names:
        fig, ax = plt.subplots(figsize=(5, 4))
        for th in cfg.dist_ths_m:
            md = report.details[f"{cls}:{th}"]
            ap = report.summary["label_aps"][cls][str(float(th))]
            ax.plot(md.recall, md.precision, label=f"{th:g} m: AP {ap:.3f}")
        ax.set(xlim=(0, 1), ylim=(0, 1.02), xlabel="recall", ylabel="precision", title=f"{cls} (LCA=0)")
        ax.legend(loc="upper right", fontsize=8)
        _save(fig, out / f"{cls}_pr.png", written)


def plot_tp_curves(report: EvalReport, cfg: EvalConfig, out: Path, written: list[Path]) -> None:
    plt = _plt()
    for cls in cfg.class_names:
        md = report.details[f"{cls}:{cfg.dist_th_tp_m}"]
        last = md.max_recall_ind
        fig, ax = plt.subplots(figsize=(5, 4))
        for metric in TP_METRICS:
            err = report.summary["label_tp_errors"][cls][metric]
            if err is None or not np.isfinite(err):
                continue
            ax.plot(md.recall[1:last + 1], getattr(md, metric)[1:last + 1], label=f"{metric} ({_TP_UNITS[metric]}): {err:.3f}")
        ax.set(xlim=(0, 1), ylim=(0, 1.5), xlabel="recall", ylabel="error", title=f"{cls}: TP errors at {cfg.dist_th_tp_m:g} m")
        ax.legend(loc="upper right", fontsize=7)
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
    ax.set(ylim=(0, 1.08), ylabel="AP (mean over thresholds)", title=f"AP per class, mAP {report.mean_ap:.3f}")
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
    ax.set(xlabel="ego distance bin (m)", ylabel="mAP (LCA=0)", ylim=(0, 1), title="AP vs distance")
    ax.legend(fontsize=8)
    _save(fig, out / "ap_vs_distance.png", written)


def write_plots(report: EvalReport, cfg: EvalConfig, out_dir: str | Path) -> list[Path]:
    """All plots into ``out_dir``; returns the written paths."""
    out = Path(out_dir)
    written: list[Path] = []
    plot_pr_curves(report, cfg, out, written)
    plot_tp_curves(report, cfg, out, written)
    plot_ap_bars(report, cfg, out, written)
    plot_confusion(report, out, written)
    plot_ap_vs_distance(report, cfg, out, written)
    return written

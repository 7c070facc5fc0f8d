"""From the precision table to AP per class, group and camera; ``metrics_summary.json``; PR plots."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lt3d.plotting import PlotStyle

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lt3d.eval.image.accumulate import RECALL_POINTS, precision_table
from lt3d.eval.image.inputs import ImageInputs
from lt3d.eval.image.matching import MatchResult


def _mean_valid(values: np.ndarray) -> float:
    """Pycocotools' summary: the mean over the entries that are not -1 (NaN when none is)."""
    valid = values[values > -1]
    return float(np.mean(valid)) if valid.size else float("nan")


def summarise(precision: np.ndarray, classes: tuple[str, ...], groups: dict[str, tuple[str, ...]]) -> dict[str, Any]:
    """AP@[.5:.95] and AP@0.5 per class with GT, their means (``stats[0]``, ``stats[1]``) and the
    group means (over the group's classes with GT; All = every class with GT).
    """
    has_gt = precision[0, 0] > -1
    ap = {c: float(np.mean(precision[:, :, k])) for k, c in enumerate(classes) if has_gt[k]}
    ap50 = {c: float(np.mean(precision[0, :, k])) for k, c in enumerate(classes) if has_gt[k]}
    group_ap = {}
    for name, members in {**groups, "All": tuple(classes)}.items():
        present = [c for c in members if c in ap]
        group_ap[name] = {
            "ap": float(np.mean([ap[c] for c in present])) if present else float("nan"),
            "ap50": float(np.mean([ap50[c] for c in present])) if present else float("nan"),
            "classes_with_gt": len(present),
        }
    return {
        "ap": ap,
        "ap50": ap50,
        "mean_ap": _mean_valid(precision),
        "mean_ap50": _mean_valid(precision[0]),
        "groups": group_ap,
    }


@dataclass(frozen=True)
class Eval2DReport:
    """``summary``: the metrics_summary.json dict; ``precision``: (T, R, K) over all images."""

    summary: dict[str, Any]
    precision: np.ndarray = field(repr=False)
    classes: tuple[str, ...] = field(repr=False)
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict, repr=False)

    def __repr__(self) -> str:
        s = self.summary
        groups = ", ".join(f"{g} {v['ap50']:.3f}" for g, v in s.get("groups", {}).items())
        return (
            f"Eval2DReport(AP@0.5 {groups}; {len(s.get('ap', {}))} classes with GT, "
            f"{s.get('num_images', '?')} images, {s.get('num_pred', '?')} predictions)"
        )

    def table(self, to: str = "arrow") -> Any:
        """One row per class with GT: ``class``, ``group``, ``num_gt``, ``ap`` (AP@[.5:.95]),
        ``ap50``. ``to``: "arrow", "pandas" or "polars".
        """
        import pyarrow as pa

        from lt3d.tables.arrow import as_frame

        classes = list(self.summary["ap"])
        group_of = {c: g for g, members in self.groups.items() if g != "All" for c in members}
        return as_frame(
            pa.table(
                {
                    "class": classes,
                    "group": [group_of.get(c) for c in classes],
                    "num_gt": [self.summary["num_gt"].get(c) for c in classes],
                    "ap": [self.summary["ap"][c] for c in classes],
                    "ap50": [self.summary["ap50"][c] for c in classes],
                }
            ),
            to,
        )

    def write(self, out_dir: str | Path, *, plots: bool = True, plot_format: str = "png", dpi: int = 150) -> list[Path]:
        """metrics_summary.json and (``plots``) a PR figure per group as ``plot_format`` (png, pdf
        or svg) at ``dpi``: the figure options of ``EvalReport.write`` and ``SweepResult.write``.
        """
        from lt3d.eval.numbers import json_safe
        from lt3d.files import write_text
        from lt3d.plotting import PlotStyle

        style = PlotStyle(plot_format, dpi)  # checked before anything is written

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        path = out / "metrics_summary.json"
        write_text(path, json.dumps(json_safe(self.summary), indent=2))
        written = [path]
        if plots:
            written += plot_pr_curves(self, out, style)
        return written


def build_report(inputs: ImageInputs, match: MatchResult, groups: dict[str, tuple[str, ...]]) -> Eval2DReport:
    k = len(inputs.classes)
    precision = precision_table(match, inputs.gt, k)
    summary = summarise(precision, inputs.classes, groups)
    per_camera = {}
    for c, cam in enumerate(inputs.cameras):
        mask = inputs.image_camera == c
        p = precision_table(match, inputs.gt, k, image_mask=mask)
        per_camera[cam] = {**summarise(p, inputs.classes, groups), "num_images": int(mask.sum())}
    summary["per_camera"] = per_camera
    summary["num_images"] = len(inputs.images)
    summary["num_gt"] = {c: int(n) for c, n in zip(inputs.classes, np.bincount(inputs.gt.label, minlength=k))}
    summary["num_pred"] = len(inputs.pred)
    summary["iou_thresholds"] = [float(t) for t in match.thresholds]
    return Eval2DReport(summary, precision, inputs.classes, dict(groups))


def plot_pr_curves(report: Eval2DReport, out: Path, style: PlotStyle | None = None) -> list[Path]:
    """One figure per group: precision vs recall at IoU 0.5 (solid) and 0.75 (dashed) per class."""
    from lt3d.plotting import DEFAULT_STYLE, legend_outside, pyplot, save_figure

    plt = pyplot()
    written: list[Path] = []
    thr = report.summary["iou_thresholds"]
    t75 = int(np.argmin(np.abs(np.asarray(thr) - 0.75)))
    for name, g in report.summary["groups"].items():
        members = [c for c in report.groups.get(name, report.classes) if c in report.summary["ap"]]
        if not members:
            continue
        fig, ax = plt.subplots(figsize=(6, 4.5))
        for cls in members:
            k = report.classes.index(cls)
            (line,) = ax.plot(
                RECALL_POINTS, report.precision[0, :, k], label=f"{cls}: AP50 {report.summary['ap50'][cls]:.3f}"
            )
            ax.plot(RECALL_POINTS, report.precision[t75, :, k], ls="--", color=line.get_color(), lw=0.8)
        ax.set(
            xlim=(0, 1),
            ylim=(0, 1.02),
            xlabel="recall",
            ylabel="precision",
            title=f"{name}: 2D PR at IoU 0.5 (solid) / 0.75 (dashed); AP50 {g['ap50']:.3f}",
        )
        legend_outside(ax)
        save_figure(fig, out / f"pr_{name}", style or DEFAULT_STYLE, written)
    return written

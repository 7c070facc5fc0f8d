"""Paired comparison of detection tables on one split: B - A with its scene-bootstrap interval.

Every table is scored under the **same** scene draws (the draws depend only on the split's scenes,
the replicate count and the seed), so a replicate that leaves out the scene holding a class's one
object leaves it out for both: the interval of the difference is far narrower than either
figure's own when the tables share their luck. ``p_better`` is the share of replicates in which
B's figure exceeds A's (replicates where a figure is undefined, e.g. a group without GT, are left
out). A table compared with itself gives exactly 0 and [0, 0].

With ``mean=True`` the comparison also gives the tables' mean figure (one method's training
seeds, say) with the percentile interval of its per-replicate means: the uncertainty of the mean
that the choice of test scenes leaves, with the tables' own spread beside it for the trainings'.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from lt3d.errors import LT3DError
from lt3d.eval.bootstrap import Replicates, interval
from lt3d.eval.numbers import format_ap
from lt3d.eval.report import EvalReport
from lt3d.tables.table import Table

if TYPE_CHECKING:
    from lt3d.plotting import PlotStyle

DEFAULT_REPLICATES = 1000


@dataclass(frozen=True)
class Comparison:
    """The reports of every table (the first is the baseline A) and ``summary`` (compare.json)."""

    names: tuple[str, ...]
    reports: tuple[EvalReport, ...]
    summary: dict[str, Any]

    def delta(self, name: str, figure: str = "All", level: int = 0) -> dict[str, float]:
        """{"delta", "lo", "hi", "p_better"} of ``name`` minus the baseline for a group, a class,
        or "mean_ap" / "nd_score".
        """
        if name not in self.summary["deltas"]:
            raise LT3DError(f"no compared table named {name!r} (compared: {', '.join(self.summary['deltas'])})")
        block = self.summary["deltas"][name]
        if figure in ("mean_ap", "nd_score"):
            return cast("dict[str, float]", block[figure])
        scope = block if level == 0 else block["lca"][str(level)]
        found = scope["groups"].get(figure, scope["classes"].get(figure))
        if found is None:
            raise LT3DError(f"no group or class {figure!r} in this comparison")
        return cast("dict[str, float]", found)

    def markdown(self) -> str:
        """Methods x Many/Medium/Few/All (LCA 0) and NDS, with each B - A and its interval."""
        groups = list(self.reports[0].groups)
        boot = self.summary["bootstrap"]
        head = "| method | " + " | ".join([*groups, "mAP", "NDS"]) + " |"
        lines = [
            f"LT3D AP % ({self.summary['protocol']}, LCA 0; groups over the classes with GT). Differences to "
            f"{self.names[0]} with {boot['level']:.0%} paired scene-bootstrap intervals ({boot['replicates']} "
            f"draws of {boot['num_scenes']} scenes, seed {boot['seed']}).",
            "",
            head,
            "|" + "---|" * (len(groups) + 3),
        ]
        for name, report in zip(self.names, self.reports):
            cells = [format_ap(report.groups[g], 1, 100) for g in groups]
            cells += [format_ap(report.mean_ap, 1, 100), format_ap(report.nd_score, 1, 100)]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")

        def with_intervals(label: str, block: dict[str, Any], point: str) -> str:
            figures = [block["groups"][g] for g in groups] + [block["mean_ap"], block["nd_score"]]
            return f"| {label} | " + " | ".join(_interval_cell(f, point) for f in figures) + " |"

        for name in self.names[1:]:
            lines.append(with_intervals(f"{name} − {self.names[0]}", self.summary["deltas"][name], "delta"))
        if "mean" in self.summary:
            lines.append(with_intervals(f"mean of the {len(self.names)} tables", self.summary["mean"], "value"))
        return "\n".join(lines) + "\n"

    def write(self, out_dir: str | Path, *, plots: bool = True, plot_format: str = "png", dpi: int = 150) -> list[Path]:
        """compare.json, compare.md and (with ``plots``) compare_deltas.<format> into ``out_dir``."""
        import json

        from lt3d.eval.numbers import json_safe
        from lt3d.files import write_text

        out = Path(out_dir)
        paths = [out / "compare.json", out / "compare.md"]
        write_text(paths[0], json.dumps(json_safe(self.summary), indent=2))
        write_text(paths[1], self.markdown())
        if plots:
            from lt3d.plotting import PlotStyle

            paths.append(plot_class_deltas(self, out / "compare_deltas", PlotStyle(plot_format, dpi)))
        return paths


def _interval_cell(d: dict[str, float], point: str = "delta") -> str:
    """``d[point] [lo, hi]`` in %: a difference ("delta") or a mean ("value") with its interval."""
    return f"{format_ap(d[point], 1, 100)} [{format_ap(d['lo'], 1, 100)}, {format_ap(d['hi'], 1, 100)}]"


def paired_delta(a: np.ndarray, b: np.ndarray, point: float, level: float) -> dict[str, float]:
    """{"delta": the point difference, "lo", "hi": the percentile interval of the per-replicate
    differences b - a, "p_better": the share of (finite) replicates with b > a}.
    """
    diff = b - a
    finite = diff[np.isfinite(diff)]
    return {
        "delta": float(point),
        **interval(diff, level),
        "p_better": float(np.mean(finite > 0)) if len(finite) else float("nan"),
    }


def paired_deltas(base: EvalReport, other: EvalReport, level: float) -> dict[str, Any]:
    """``other - base`` of two reports scored with the same bootstrap draws: mean_ap, nd_score,
    groups and classes at LCA 0, and the other levels under ``lca``.
    """
    ra, rb = base.replicates, other.replicates
    sa, sb = base.summary, other.summary

    def per_level(li: int, lv: int) -> dict[str, Any]:
        key = str(lv)
        return {
            "groups": {
                g: paired_delta(
                    ra.groups[g][:, li],
                    rb.groups[g][:, li],
                    sb["lt3d"]["groups"][g][key] - sa["lt3d"]["groups"][g][key],
                    level,
                )
                for g in ra.groups
            },
            "classes": {
                c: paired_delta(
                    ra.class_ap[:, li, i],
                    rb.class_ap[:, li, i],
                    np.mean(list(sb["lt3d"]["lca_aps"][key][c].values()))
                    - np.mean(list(sa["lt3d"]["lca_aps"][key][c].values())),
                    level,
                )
                for i, c in enumerate(ra.classes)
            },
        }

    return {
        "mean_ap": paired_delta(ra.mean_ap, rb.mean_ap, other.mean_ap - base.mean_ap, level),
        "nd_score": paired_delta(ra.nd_score, rb.nd_score, other.nd_score - base.nd_score, level),
        **per_level(0, 0),
        "lca": {str(lv): per_level(li, lv) for li, lv in enumerate(ra.levels) if lv != 0},
    }


def mean_of_reports(reports: Sequence[EvalReport], level: float) -> dict[str, Any]:
    """The reports' mean figures, each with the percentile interval of its per-replicate means
    (the reports scored under the same draws): mean_ap, nd_score, groups and classes at LCA 0,
    the other levels under ``lca``; each {"value", "lo", "hi"}. A group without GT is NaN.
    """
    reps = [r.replicates for r in reports]

    def block(points: Sequence[float], replicates: Sequence[np.ndarray]) -> dict[str, float]:
        return {"value": float(np.mean(points)), **interval(np.mean(np.stack(replicates), axis=0), level)}

    def per_level(li: int, lv: int) -> dict[str, Any]:
        key = str(lv)
        return {
            "groups": {
                g: block([r.summary["lt3d"]["groups"][g][key] for r in reports], [rep.groups[g][:, li] for rep in reps])
                for g in reps[0].groups
            },
            "classes": {
                c: block(
                    [np.mean(list(r.summary["lt3d"]["lca_aps"][key][c].values())) for r in reports],
                    [rep.class_ap[:, li, i] for rep in reps],
                )
                for i, c in enumerate(reps[0].classes)
            },
        }

    return {
        "tables": len(reports),
        "mean_ap": block([r.mean_ap for r in reports], [rep.mean_ap for rep in reps]),
        "nd_score": block([r.nd_score for r in reports], [rep.nd_score for rep in reps]),
        **per_level(0, 0),
        "lca": {str(lv): per_level(li, lv) for li, lv in enumerate(reps[0].levels) if lv != 0},
    }


def _names(names: Sequence[str] | None, count: int, what: str) -> tuple[str, ...]:
    """The given names (one per table or report), or A, B, C, ..."""
    names = tuple(names) if names is not None else tuple(chr(ord("A") + i) for i in range(count))
    if len(names) != count:
        raise LT3DError(f"names: {len(names)} name(s) for {count} {what}")
    return names


def _same_draws(a: Replicates, b: Replicates) -> bool:
    return a.draws.scenes == b.draws.scenes and np.array_equal(a.draws.counts, b.draws.counts)


def compare(
    gt: Table,
    baseline: Table,
    *others: Table,
    protocol: Any = None,
    names: Sequence[str] | None = None,
    frames: Table | None = None,
    bike_racks: Table | None = None,
    bootstrap: int = DEFAULT_REPLICATES,
    seed: int = 0,
    ci: float = 0.95,
    allow_missing_samples: bool = False,
    allow_train_overlap: bool = False,
    max_boxes_policy: str = "error",
    mean: bool = False,
    progress: Callable[[str], None] | None = None,
) -> Comparison:
    """Score ``baseline`` and each of ``others`` on one split under the same scene draws; each
    other minus the baseline, per group and class at every LCA level and for mAP and NDS.

    Args:
        gt: the ground truth, as for ``lt3d.evaluate`` (so are ``frames``, ``bike_racks``,
            ``allow_missing_samples``, ``allow_train_overlap`` and ``max_boxes_policy``).
        baseline: the table the others are compared with (A).
        *others: one or more tables to compare with it.
        protocol: as ``lt3d.evaluate``; None infers it from the baseline and uses it for every table.
        names: a name per table (default A, B, C, ...).
        frames: the Frames table (its ``scene`` column gives the scenes resampled).
        bike_racks: bicycle racks (nuScenes).
        bootstrap: replicates (>= 1).
        seed: the draws' seed.
        ci: the intervals' confidence level.
        allow_missing_samples: as ``lt3d.evaluate``.
        allow_train_overlap: as ``lt3d.evaluate``.
        max_boxes_policy: as ``lt3d.evaluate``.
        mean: also the tables' mean with its interval (``mean_of_reports``; summary["mean"]), for
            tables that are draws of one method (its training seeds).
        progress: called with a short message per table.

    Returns:
        The ``Comparison``; ``summary`` is compare.json.
    """
    from lt3d.eval.evaluate import evaluate

    tables = (baseline, *others)
    if not others:
        raise LT3DError("compare needs at least two tables: a baseline and one to compare with it")
    names = _names(names, len(tables), "tables")
    if len(set(names)) != len(names):
        raise LT3DError(f"names: each table needs its own name, got {', '.join(names)}")
    if isinstance(bootstrap, bool) or not isinstance(bootstrap, (int, np.integer)) or bootstrap < 1:
        raise LT3DError(f"bootstrap: a paired comparison needs at least 1 replicate, got {bootstrap!r}")
    say = progress or (lambda _msg: None)
    reports = []
    for name, table in zip(names, tables):
        say(f"scoring {name}")
        report = evaluate(
            gt,
            table,
            protocol,
            frames=frames,
            bike_racks=bike_racks,
            allow_missing_samples=allow_missing_samples,
            allow_train_overlap=allow_train_overlap,
            max_boxes_policy=max_boxes_policy,
            bootstrap=bootstrap,
            seed=seed,
            ci=ci,
        )
        if protocol is None:
            protocol = report.config  # the baseline's protocol for every table
        reports.append(report)
    first = reports[0]
    for name, report in zip(names[1:], reports[1:]):
        if not _same_draws(first.replicates, report.replicates):  # one GT, one seed: cannot happen
            raise LT3DError(f"{name} was not scored under the baseline's scene draws")
    boot = first.summary["bootstrap"]
    summary = {
        "protocol": first.protocol,
        "baseline": names[0],
        "methods": list(names),
        "bootstrap": {k: boot[k] for k in ("replicates", "unit", "level", "seed", "num_scenes", "method", "notes")},
        "figures": {
            name: {
                "mean_ap": r.mean_ap,
                "nd_score": r.nd_score,
                "groups": r.summary["lt3d"]["groups"],
                "classes": r.summary["mean_dist_aps"],
            }
            for name, r in zip(names, reports)
        },
        "deltas": {name: paired_deltas(first, r, ci) for name, r in zip(names[1:], reports[1:])},
        "num_gt": first.summary["lt3d"]["num_gt"],
        "num_objects": first.summary["lt3d"]["num_objects"],
        "group_definition": first.summary["lt3d"]["group_definition"],
    }
    if mean:
        summary["mean"] = mean_of_reports(reports, ci)
    return Comparison(names, tuple(reports), summary)


def plot_class_deltas(comparison: Comparison, path: Path, style: PlotStyle) -> Path:
    """Per compared table, B - A per class at LCA 0 with its interval, sorted, coloured by group."""
    from lt3d.plotting import legend_outside, pyplot, save_figure

    plt = pyplot()
    others = comparison.names[1:]
    cfg = comparison.reports[0].config
    group_of = {c: g for g, members in cfg.taxonomy.groups.items() for c in members}
    colours = {g: f"C{i}" for i, g in enumerate(cfg.taxonomy.groups)}
    if any(c not in group_of for c in cfg.class_names):  # a taxonomy without groups (nuScenes' 10)
        colours["classes" if not cfg.taxonomy.groups else "other"] = "0.3"
        group_of = {c: group_of.get(c, "classes" if not cfg.taxonomy.groups else "other") for c in cfg.class_names}
    n_cls = len(cfg.class_names)
    fig, axes = plt.subplots(
        len(others), 1, figsize=(max(7.0, 0.45 * n_cls), 4.2 * len(others)), squeeze=False, layout="constrained"
    )
    for ax, name in zip(axes[:, 0], others):
        classes = comparison.summary["deltas"][name]["classes"]
        has_gt = [c for c in cfg.class_names if comparison.summary["num_gt"][c] > 0]
        order = sorted(has_gt, key=lambda c: classes[c]["delta"])
        x = np.arange(len(order))
        for group, colour in colours.items():
            idx = [i for i, c in enumerate(order) if group_of.get(c) == group]
            if not idx:
                continue
            d = np.array([classes[order[i]]["delta"] for i in idx])
            lo = np.array([classes[order[i]]["lo"] for i in idx])
            hi = np.array([classes[order[i]]["hi"] for i in idx])
            ax.errorbar(
                x[idx],
                100 * d,
                yerr=100 * np.clip([d - lo, hi - d], 0, None),
                fmt="o",
                color=colour,
                capsize=2,
                label=group,
            )
        ax.axhline(0, color="0.4", linewidth=0.8)
        ax.set_xticks(x, order, rotation=60, ha="right", fontsize=8)
        all_d = comparison.summary["deltas"][name]["groups"]["All"]
        ax.set(
            ylabel="AP difference (points)",
            title=f"{name} − {comparison.names[0]}: All {_interval_cell(all_d)}, P(better) {all_d['p_better']:.2f}",
        )
        legend_outside(ax)
    boot = comparison.summary["bootstrap"]
    fig.suptitle(
        f"per-class AP difference, LCA 0, {boot['level']:.0%} paired scene-bootstrap intervals "
        f"({boot['replicates']} draws of {boot['num_scenes']} scenes); classes without GT left out",
        fontsize=9,
    )
    return save_figure(fig, path, style)


FORMATS = ("md", "latex", "csv")


@dataclass(frozen=True)
class ReportsTable:
    """Saved reports side by side, as a paper's table: methods x Many/Medium/Few/All (LCA 0, the
    classes with GT) and NDS, in %, each with its scene-bootstrap interval where the report has
    one. Unpaired: for paired differences, score the tables with ``compare``.
    """

    names: tuple[str, ...]
    reports: tuple[EvalReport, ...]

    @property
    def groups(self) -> list[str]:
        return list(self.reports[0].groups)

    def cells(self, report: EvalReport) -> list[str]:
        boot = report.summary.get("bootstrap")
        out = []
        for g in self.groups:
            value = format_ap(report.groups[g], 1, 100)
            if boot is not None:
                band = boot["groups"][g]
                value += f" [{format_ap(band['lo'], 1, 100)}, {format_ap(band['hi'], 1, 100)}]"
            out.append(value)
        out.append("" if "av2" in report.summary else format_ap(report.nd_score, 1, 100))
        return out

    def render(self, fmt: str = "md") -> str:
        if fmt not in FORMATS:
            raise LT3DError(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
        head = ["method", *self.groups, "NDS"]
        rows = [[name, *self.cells(r)] for name, r in zip(self.names, self.reports)]
        if fmt == "csv":
            import csv
            import io

            buffer = io.StringIO()
            writer = csv.writer(buffer, lineterminator="\n")
            writer.writerows([head, *rows])
            return buffer.getvalue()
        if fmt == "latex":

            def tex(text: str) -> str:
                return text.replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")

            lines = [
                r"\begin{tabular}{l" + "r" * (len(head) - 1) + "}",
                r"\toprule",
                " & ".join(tex(h) for h in head) + r" \\",
                r"\midrule",
            ]
            lines += [" & ".join(tex(c) for c in row) + r" \\" for row in rows]
            lines += [r"\bottomrule", r"\end{tabular}"]
            return "\n".join(lines) + "\n"
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines) + "\n"


def table_of_reports(reports: Sequence[EvalReport], names: Sequence[str] | None = None) -> ReportsTable:
    """``ReportsTable`` of saved (``lt3d.read_report``) or fresh reports of one protocol."""
    reports = tuple(reports)
    if len(reports) < 1:
        raise LT3DError("reports: give at least one report")
    names = _names(names, len(reports), "reports")
    protocols = {r.protocol for r in reports}
    if len(protocols) > 1:
        raise LT3DError(
            f"reports: scored under different protocols ({', '.join(sorted(protocols))}); their figures do not compare"
        )
    return ReportsTable(names, reports)


def plot_per_class_bars(table: ReportsTable, path: Path, style: PlotStyle) -> Path:
    """Grouped bars: each class's AP (LCA 0) per method, classes in group order, no-GT classes
    left out.
    """
    from lt3d.plotting import legend_outside, pyplot, save_figure

    plt = pyplot()
    first = table.reports[0]
    tax = first.config.taxonomy if first.config is not None else None
    order = [c for g in (tax.groups.values() if tax else []) for c in g] or list(first.summary["mean_dist_aps"])
    order = [c for c in order if first.summary["lt3d"]["num_gt"].get(c, 0) > 0]
    x = np.arange(len(order))
    width = 0.8 / len(table.reports)
    fig, ax = plt.subplots(figsize=(max(7.0, 0.5 * len(order)), 4.2))
    for i, (name, report) in enumerate(zip(table.names, table.reports)):
        aps = [report.summary["mean_dist_aps"].get(c, np.nan) for c in order]
        ax.bar(x + (i - (len(table.reports) - 1) / 2) * width, aps, width, label=name)
    ax.set_xticks(x, order, rotation=60, ha="right", fontsize=8)
    ax.set(
        ylim=(0, 1.05),
        ylabel="AP (LCA 0, mean over thresholds)",
        title=f"AP per class ({first.protocol}); classes without GT left out",
    )
    legend_outside(ax)
    return save_figure(fig, path, style)

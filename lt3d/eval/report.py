"""``EvalReport``: the evaluation result, serialisable to the devkit's JSON layout plus ``lt3d``."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pyarrow as pa

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lt3d.eval.accumulate import MetricData
from lt3d.eval.numbers import format_ap, json_safe

PLOT_SETS = ("none", "summary", "all")


@dataclass(frozen=True)
class EvalReport:
    """Result of one evaluation.

    ``summary`` keeps the nuScenes devkit's metrics_summary.json keys (``label_aps``, ``mean_dist_aps``,
    ``mean_ap``, ``label_tp_errors``, ``tp_errors``, ``tp_scores``, ``nd_score``, ``eval_time``, ``cfg``)
    with LT3D additions under ``lt3d`` and, for av2-lt3d, the AV2 metrics under ``av2``. The headline
    ``mean_ap`` is the LCA=0 mAP.
    """

    summary: dict[str, Any]
    details: dict[str, MetricData] = field(default_factory=dict, repr=False)
    hier_details: dict[str, list[float]] = field(default_factory=dict, repr=False)
    config: Any = field(default=None, repr=False, compare=False)  # the EvalConfig it was scored under
    # lt3d.eval.bootstrap.Replicates when evaluated with bootstrap=N: every replicate's figures
    replicates: Any = field(default=None, repr=False, compare=False)
    # pyarrow.Table of every evaluated box's match (evaluate(..., details=True)): details.parquet
    box_details: Any = field(default=None, repr=False, compare=False)

    @property
    def mean_ap(self) -> float:
        return float(self.summary["mean_ap"])

    @property
    def nd_score(self) -> float:
        return float(self.summary["nd_score"])

    @property
    def protocol(self) -> str:
        return str(self.summary.get("cfg", {}).get("name", "?"))

    @property
    def groups(self) -> dict[str, float]:
        """Group -> mAP at LCA 0 (Many/Medium/Few/All) over the group's classes **that have GT in
        the evaluated split** (NaN where none has; ``summary["lt3d"]["group_classes"]`` says how
        many). The devkit's rule, a class without GT counting 0, is ``summary["lt3d"]["groups_ap0"]``
        and, over every class, ``mean_ap``.
        """
        return {g: float(v["0"]) for g, v in self.summary.get("lt3d", {}).get("groups", {}).items()}

    def ci(self, figure: str = "All", level: int = 0) -> tuple[float, float]:
        """(lo, hi) of the scene-bootstrap interval of a group ("Many", "Few", "All", ...), a class,
        or "mean_ap" / "nd_score", at an LCA level; needs ``evaluate(..., bootstrap=N)``.
        """
        from lt3d.errors import LT3DError

        block = self.summary.get("bootstrap")
        if block is None:
            raise LT3DError(
                "this report has no bootstrap intervals: evaluate with `bootstrap=N` (N scene-bootstrap draws)"
            )
        if figure in ("mean_ap", "nd_score"):
            found = block[figure]
        else:
            scope = block if level == 0 else block.get("lca", {}).get(str(level))
            if scope is None:
                raise LT3DError(f"no LCA level {level} in this report (levels: 0, {', '.join(block.get('lca', {}))})")
            found = scope["groups"].get(figure, scope["classes"].get(figure))
            if found is None:
                raise LT3DError(f"no group or class {figure!r} in this report's intervals")
        return float(found["lo"]), float(found["hi"])

    def __repr__(self) -> str:
        """Both headline conventions, named: ``mAP`` is the devkit's (over every class of the
        protocol, a class without GT counting 0); the groups and All average the classes that have
        GT in the evaluated split, with how many that is.
        """
        lt3d = self.summary.get("lt3d", {})
        counts, counted = lt3d.get("counts", {}), lt3d.get("group_classes", {})
        n_classes = len(self.summary.get("mean_dist_aps", {}))

        def group(g: str, v: float) -> str:
            c = counted.get(g)
            return f"{g} {format_ap(v)}" + (f" ({c['averaged']}/{c['classes']})" if c else "")

        groups = ", ".join(group(g, v) for g, v in self.groups.items())
        # AV2's summary is av2's own CDS; an NDS there would rest on AVE = AAE = 1 placeholders
        nds = "" if "av2" in self.summary else f", NDS {format_ap(self.nd_score)}"
        return (
            f"EvalReport({self.protocol}: mAP {format_ap(self.mean_ap)} over {n_classes} classes (no GT: 0){nds}; "
            f"over the classes with GT: {groups}; {counts.get('num_samples', '?')} samples)"
        )

    def table(self, to: str = "arrow", *, long: bool = False) -> Any:
        """One row per class: ``class``, ``group``, ``num_gt``, ``num_pred``, ``ap`` (LCA 0, mean
        over the distance thresholds, as ``mean_dist_aps``), ``ap_lca1``/``ap_lca2`` where the
        protocol has them, ``ap_<t>m`` per threshold, and the TP errors. ``to``: "arrow",
        "pandas" or "polars".

        ``long=True``: one row per figure instead, ``class``, ``group``, ``lca`` (an int),
        ``metric`` ("ap", "ap_<t>m", or a TP error at LCA 0) and ``value``: what a paper's table
        or a plotting library groups by.
        """
        import numpy as np
        import pyarrow as pa

        from lt3d.tables.arrow import as_frame

        if long:
            return as_frame(self._long_table(), to)

        s, lt3d = self.summary, self.summary.get("lt3d", {})
        classes = list(s["mean_dist_aps"])
        group_of = {}
        if self.config is not None:
            group_of = {c: g for g, members in self.config.taxonomy.groups.items() for c in members}
        cols: dict[str, Any] = {
            "class": classes,
            "group": [group_of.get(c) for c in classes],
            "num_gt": [lt3d.get("num_gt", {}).get(c) for c in classes],
            "num_pred": [lt3d.get("num_pred", {}).get(c) for c in classes],
            "ap": [s["mean_dist_aps"][c] for c in classes],
        }
        for level, aps in lt3d.get("lca_aps", {}).items():
            if level != "0":
                cols[f"ap_lca{level}"] = [float(np.mean(list(aps[c].values()))) for c in classes]
        for th in s["label_aps"][classes[0]] if classes else ():
            cols[f"ap_{float(th):g}m"] = [s["label_aps"][c][th] for c in classes]
        for metric in s.get("tp_errors", {}):
            cols[metric] = [float(s["label_tp_errors"][c][metric]) for c in classes]
        return as_frame(pa.table(cols), to)

    def _long_table(self) -> pa.Table:
        import numpy as np
        import pyarrow as pa

        s, lt3d = self.summary, self.summary.get("lt3d", {})
        group_of = {}
        if self.config is not None:
            group_of = {c: g for g, members in self.config.taxonomy.groups.items() for c in members}
        rows: dict[str, list[Any]] = {"class": [], "group": [], "lca": [], "metric": [], "value": []}

        def add(cls: str, lca: int, metric: str, value: float) -> None:
            for key, v in zip(rows, (cls, group_of.get(cls), lca, metric, float(value))):
                rows[key].append(v)

        levels = lt3d.get("lca_aps") or {"0": s["label_aps"]}
        for level, aps in levels.items():
            for cls, per_th in aps.items():
                add(cls, int(level), "ap", np.mean(list(per_th.values())))
                for th, value in per_th.items():
                    add(cls, int(level), f"ap_{float(th):g}m", value)
        for cls, errors in s.get("label_tp_errors", {}).items():
            for metric, value in errors.items():
                add(cls, 0, metric, value)
        return pa.table(
            {
                "class": pa.array(rows["class"], pa.string()),
                "group": pa.array(rows["group"], pa.string()),
                "lca": pa.array(rows["lca"], pa.int8()),
                "metric": pa.array(rows["metric"], pa.string()),
                "value": pa.array(rows["value"], pa.float64()),
            }
        )

    def plot(
        self, out_dir: str | Path, *, plots: str = "summary", plot_format: str = "png", dpi: int = 150
    ) -> list[Path]:
        """The evaluator's figures into ``out_dir`` ("summary": AP per class and group, confusion,
        AP vs distance; "all" adds the per-class PR and TP-error curves); returns the paths.
        """
        from lt3d.eval.plots import write_plots

        if self.config is None:
            from lt3d.errors import LT3DError

            raise LT3DError(
                "this report carries no EvalConfig (it was not made by lt3d.eval.evaluate); "
                "pass it to lt3d.eval.plots.write_plots"
            )
        return write_plots(self, self.config, out_dir, per_class=plots == "all", plot_format=plot_format, dpi=dpi)

    def summary_json(self) -> str:
        # NaN as the devkit writes it (Python's NaN literal), so that the devkit's
        # DetectionMetrics.deserialize reads the file back; null would not load.
        return json.dumps(self.summary, indent=2)

    def details_json(self) -> str:
        """The devkit's metrics_details.json: ``"class:threshold"`` -> MetricData (loadable with
        ``DetectionMetricDataList.deserialize``).
        """
        return json.dumps({key: md.serialize() for key, md in self.details.items()})

    def lca_details_json(self) -> str:
        """The hierarchical precision curves, ``"class:threshold/lcaN"`` -> {"precision": [...]}."""
        return json.dumps(json_safe({key: {"precision": prec} for key, prec in self.hier_details.items()}))

    def write(
        self, out_dir: str | Path, *, plots: str = "none", plot_format: str = "png", dpi: int = 150
    ) -> list[Path]:
        """Write metrics_summary.json, metrics_details.json, (with hierarchical levels)
        metrics_details_lca.json and (evaluated with ``details=True``) details.parquet, each atomically,
        and with ``plots`` ("summary" or "all", as ``lt3d-fuse eval --plots``) the figures under
        ``plots/``; returns the paths.
        """
        from lt3d.files import write_text

        if plots not in PLOT_SETS:
            from lt3d.errors import LT3DError

            raise LT3DError(f"plots must be one of {', '.join(PLOT_SETS)}, not {plots!r}")
        out = Path(out_dir)
        paths = [out / "metrics_summary.json", out / "metrics_details.json"]
        write_text(paths[0], self.summary_json())
        write_text(paths[1], self.details_json())
        if self.hier_details:
            paths.append(out / "metrics_details_lca.json")
            write_text(paths[-1], self.lca_details_json())
        if self.box_details is not None:
            import pyarrow.parquet as pq

            from lt3d.files import atomic_write_bytes

            paths.append(out / "details.parquet")
            atomic_write_bytes(paths[-1], lambda tmp: pq.write_table(self.box_details, tmp))
        if plots != "none":
            paths += self.plot(out / "plots", plots=plots, plot_format=plot_format, dpi=dpi)
        return paths


def read_report(folder: str | Path) -> EvalReport:
    """A report folder that ``lt3d-fuse eval`` (or ``EvalReport.write``) wrote, as an ``EvalReport``
    again: its summary, curves, hierarchical curves, per-box details where written, and the
    protocol it was scored under (so ``table()``, ``plot()`` and ``ci()`` work). The bootstrap's
    replicates are not saved; their intervals are, in the summary.
    """
    import dataclasses

    import numpy as np

    from lt3d.errors import LT3DError

    folder = Path(folder)
    path = folder / "metrics_summary.json"
    if not path.is_file():
        raise LT3DError(f"{folder}: not a report folder (no metrics_summary.json)")
    try:
        summary = json.loads(path.read_text())
        details_path = folder / "metrics_details.json"
        raw = json.loads(details_path.read_text()) if details_path.is_file() else {}
        lca_path = folder / "metrics_details_lca.json"
        hier_raw = json.loads(lca_path.read_text()) if lca_path.is_file() else {}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LT3DError(f"{folder}: an unreadable report file ({exc})") from None
    details = {
        key: MetricData(**{k: np.asarray(v, dtype=np.float64) for k, v in md.items()}) for key, md in raw.items()
    }
    hier = {key: [float("nan") if v is None else v for v in value["precision"]] for key, value in hier_raw.items()}
    config = None
    cfg = summary.get("cfg", {})
    from lt3d.eval.config import PROTOCOLS, load_config

    if cfg.get("name") in PROTOCOLS:
        base = load_config(cfg["name"], taxonomy=cfg.get("taxonomy"))
        config = dataclasses.replace(
            base,
            class_range_m={**base.class_range_m, **cfg.get("class_range", {})},
            dist_ths_m=tuple(cfg.get("dist_ths", base.dist_ths_m)),
            dist_th_tp_m=cfg.get("dist_th_tp", base.dist_th_tp_m),
            min_recall=cfg.get("min_recall", base.min_recall),
            min_precision=cfg.get("min_precision", base.min_precision),
            mean_ap_weight=cfg.get("mean_ap_weight", base.mean_ap_weight),
            lca_levels=tuple(cfg.get("lca_levels", base.lca_levels)),
            ap_interp=cfg.get("ap_interp", base.ap_interp),
        )
    box_details = None
    if (folder / "details.parquet").is_file():
        import pyarrow.parquet as pq

        box_details = pq.read_table(folder / "details.parquet")
    return EvalReport(summary=summary, details=details, hier_details=hier, config=config, box_details=box_details)

"""``EvalReport``: the evaluation result, serialisable to the devkit's JSON layout plus ``lt3d``."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lt3d.eval.accumulate import MetricData


def json_safe(value: Any) -> Any:
    """NaN/inf -> None, recursively (JSON has no NaN)."""
    if isinstance(value, float):
        return None if not math.isfinite(value) else value
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


@dataclass(frozen=True)
class EvalReport:
    """Result of one evaluation.

    ``summary`` keeps the nuScenes devkit's metrics_summary.json keys (``label_aps``, ``mean_dist_aps``,
    ``mean_ap``, ``label_tp_errors``, ``tp_errors``, ``tp_scores``, ``nd_score``, ``eval_time``, ``cfg``)
    with LT3D additions under ``lt3d`` and, for av2-lt3d, the AV2 metrics under ``av2``. The headline
    ``mean_ap`` is the LCA=0 mAP.
    """

    summary: dict[str, Any]
    details: dict[str, MetricData] = field(default_factory=dict)
    hier_details: dict[str, list[float]] = field(default_factory=dict)

    @property
    def mean_ap(self) -> float:
        return float(self.summary["mean_ap"])

    @property
    def nd_score(self) -> float:
        return float(self.summary["nd_score"])

    def summary_json(self) -> str:
        # NaN as the devkit writes it (Python's NaN literal), so that the devkit's
        # DetectionMetrics.deserialize reads the file back; null would not load.
        return json.dumps(self.summary, indent=2)

    def details_json(self) -> str:
        """The devkit's metrics_details.json: ``"class:threshold"`` -> MetricData (loadable with
        ``DetectionMetricDataList.deserialize``)."""
        return json.dumps({key: md.serialize() for key, md in self.details.items()})

    def lca_details_json(self) -> str:
        """The hierarchical precision curves, ``"class:threshold/lcaN"`` -> {"precision": [...]}."""
        return json.dumps(json_safe({key: {"precision": prec} for key, prec in self.hier_details.items()}))

    def write(self, out_dir: str | Path) -> list[Path]:
        """Write metrics_summary.json, metrics_details.json and (with hierarchical levels)
        metrics_details_lca.json, each atomically; returns the paths."""
        from lt3d.tables.io import write_text

        out = Path(out_dir)
        paths = [out / "metrics_summary.json", out / "metrics_details.json"]
        write_text(paths[0], self.summary_json())
        write_text(paths[1], self.details_json())
        if self.hier_details:
            paths.append(out / "metrics_details_lca.json")
            write_text(paths[2], self.lca_details_json())
        return paths


def format_ap(value: float, digits: int = 3, scale: float = 1.0) -> str:
    """An AP for tables and plots: ``n/a`` when NaN (a group whose classes have no GT)."""
    return "n/a" if value != value else f"{scale * value:.{digits}f}"

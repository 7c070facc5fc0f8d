"""Per-box details of an evaluation (``eval --details`` -> details.parquet): for each evaluated
prediction, the GT it matched at each threshold, the distance, TP/FP, and whether a hierarchical
level ignores it; for each evaluated GT box, whether and by which prediction it was matched.

One table, a row a box: ``side`` is "pred" or "gt"; columns that do not apply to a side are null.
``row`` is the box's row in its input table (the GT after any raw-category mapping, the
predictions after any ``max_boxes_policy="truncate"``); ``annotation`` the GT's annotation token
where the GT table has that column. Boxes the protocol's filters removed (range, zero points, bike
racks) are not listed. Threshold columns are named by the threshold in metres, e.g. ``tp_2m``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from lt3d.eval.config import EvalConfig
from lt3d.eval.inputs import EvalInputs, gt_in_taxonomy
from lt3d.eval.metrics import MatchedPredictions
from lt3d.tables.table import Table


def details_table(gt: Table, inputs: EvalInputs, cfg: EvalConfig, matched: MatchedPredictions) -> pa.Table:
    """The details table (see the module docstring); ``tp_<t>`` is a prediction's TP flag and a
    GT box's matched flag.
    """
    gt = gt_in_taxonomy(gt, cfg)
    classes = np.asarray(cfg.class_names, dtype=object)
    samples = np.asarray(inputs.sample_tokens, dtype=object)
    n_pred, n_gt = len(inputs.pred), len(inputs.gt)
    annotation = np.asarray(gt.data.column("annotation").to_pylist(), dtype=object) if gt.has("annotation") else None
    cols: dict[str, list[Any] | np.ndarray | pa.Array] = {
        "side": ["pred"] * n_pred + ["gt"] * n_gt,
        "sample_token": np.concatenate([samples[inputs.pred.sample], samples[inputs.gt.sample]]).tolist(),
        "label": np.concatenate([classes[inputs.pred.label], classes[inputs.gt.label]]).tolist(),
        "score": pa.array(
            np.r_[inputs.pred.score, np.zeros(n_gt)], mask=np.r_[np.zeros(n_pred, bool), np.ones(n_gt, bool)]
        ),
        "row": np.r_[inputs.pred.row, inputs.gt.row].astype(np.int64),
    }
    if annotation is not None:
        cols["annotation"] = [None] * n_pred + annotation[inputs.gt.row].tolist()
    on_gt = np.r_[np.zeros(n_pred, bool), np.ones(n_gt, bool)]  # the mask of a predictions-only column
    for t, threshold in enumerate(matched.thresholds):
        key = f"{threshold:g}m"
        match = matched.match[t]
        hit = match >= 0
        gt_row = np.where(hit, inputs.gt.row[np.maximum(match, 0)], -1)
        # each GT's matching prediction (its row in the prediction table), -1 for a miss
        by = np.full(n_gt, -1, np.int64)
        by[match[hit]] = inputs.pred.row[hit]
        cols[f"tp_{key}"] = pa.array(np.r_[hit, by >= 0], pa.bool_())
        cols[f"dist_{key}"] = pa.array(
            np.r_[matched.dist[t], np.zeros(n_gt)], mask=on_gt | np.r_[~hit, np.zeros(n_gt, bool)]
        )
        cols[f"match_row_{key}"] = pa.array(np.r_[gt_row, by], pa.int64(), mask=np.r_[~hit, by < 0])
        if annotation is not None:
            tokens: list[str | None] = np.where(hit, annotation[np.where(hit, gt_row, 0)], None).tolist()  # type: ignore[call-overload]
            cols[f"match_annotation_{key}"] = pa.array([*tokens, *[None] * n_gt], pa.string())
        for level in matched.levels:
            if level > 0 and t < len(cfg.dist_ths_m):
                ignored = matched.ignored(slice(None), t, level)
                cols[f"ignored_lca{level}_{key}"] = pa.array(
                    np.r_[ignored, np.zeros(n_gt, bool)], pa.bool_(), mask=on_gt
                )
    return pa.table(cols)

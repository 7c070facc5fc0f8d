"""Ensembling 3D detection tables: weighted boxes fusion in the bird's-eye view with rotated IoU,
and NMS / soft-NMS baselines.

Uses: several LiDAR detectors, the training seeds of one detector, test-time flips, detectors
trained at different ranges. Per sample (and class, unless class-agnostic), every table's boxes
are pooled and taken in descending ``score x weight`` (the table's weight); each joins the cluster
whose **current fused box** it overlaps most with rotated BEV IoU above ``iou_threshold``, or starts
a new one — the clustering of ensemble-boxes' ``weighted_boxes_fusion``. A cluster's fused box is
the mean of its members weighted by ``score x weight``: centre, sizes, z and velocity (velocity
over the members that have one); the yaw is a weighted circular mean after each member's yaw is
aligned to the highest-weighted member's modulo pi (a box and its 180-degree turn have one
footprint, and a plain circular mean of 0 and pi would point sideways). The output holds the box
columns, score and label, and ``ensemble_members`` / ``ensemble_tables`` (how many boxes, and of
how many tables, each fused box rests on).

The fused score follows WBF's ``conf_type``s and stays in [0, 1]: ``avg`` (WBF's default: the
mean weighted score x min(tables, members) / total weight), ``max`` (the highest weighted score /
the largest weight), ``box-and-model-avg`` and ``absent-model-aware-avg``. WBF's ``avg`` exceeds
1 when unequal weights meet several boxes of one table in a cluster; here it is clipped to 1 and
the summary counts the clipped boxes. ``nms``: greedy NMS with rotated IoU over the pooled boxes
(scores x weight / total weight, as ensemble-boxes' ``nms``); ``soft-nms``: Gaussian soft-NMS,
whose decayed scores are written (ensemble-boxes returns the undecayed ones).

A fused table can hold more boxes per sample than any input (boxes no other table confirms stay):
``max_per_sample`` (default 500, the nuScenes detection challenge's limit, which its evaluation
refuses to exceed) keeps each sample's top-scoring boxes and counts the rest as ``capped``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from lt3d.bev_iou import nms_per_class, rotated_iou_bev
from lt3d.errors import LT3DError
from lt3d.fusion.stage import ComposableStage, Evidence, StageResult, StageSummary, check_lidar
from lt3d.tables.schema import TableKind
from lt3d.tables.table import Table, column_codes, rank_in_group, table_from_columns

METHODS = ("wbf", "nms", "soft-nms")
SCORES = ("avg", "max", "box-and-model-avg", "absent-model-aware-avg")
BOX_COLUMNS = ("x", "y", "z", "length", "width", "height", "yaw", "vx", "vy")
# The pooled boxes of every input (and the fused rows): named numpy columns plus the name lists.
Pool = dict[str, Any]


@dataclass(frozen=True, repr=False)
class Ensemble(ComposableStage):
    """Fuse several Boxes3D tables of the same samples into one.

    Attributes:
        method: "wbf", "nms" or "soft-nms".
        iou_threshold: rotated BEV IoU above which boxes cluster (WBF) or suppress (NMS).
        score: WBF's fused-score rule (``SCORES``).
        weights: one weight per table (default 1 each).
        class_agnostic: cluster boxes of every class together (the fused label is the class with
            the largest summed weighted score).
        skip_score: boxes scoring below this are dropped first.
        soft_nms_sigma: the Gaussian's sigma (soft-NMS).
        soft_nms_min_score: soft-NMS drops boxes whose decayed score falls below this.
        max_per_sample: keep each sample's top-scoring boxes up to this many (None: all).

    As a stage, ``Ensemble()(lidar, Evidence(others=(t2, t3)))`` fuses ``lidar`` with the others;
    ``ensemble([t1, t2, t3])`` says the same.
    """

    method: str = "wbf"
    iou_threshold: float = 0.55
    score: str = "avg"
    weights: tuple[float, ...] | None = None
    class_agnostic: bool = False
    skip_score: float = 0.0
    soft_nms_sigma: float = 0.5
    soft_nms_min_score: float = 0.001
    max_per_sample: int | None = 500
    name: str = "ensemble"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise LT3DError(f"ensemble: method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.score not in SCORES:
            raise LT3DError(f"ensemble: score must be one of {', '.join(SCORES)}, got {self.score!r}")
        if not 0 <= self.iou_threshold < 1:
            raise LT3DError(f"ensemble: iou_threshold must be in [0, 1), got {self.iou_threshold}")
        if self.weights is not None:
            w = np.asarray(self.weights, dtype=np.float64)
            if w.ndim != 1 or not len(w) or not np.isfinite(w).all() or (w <= 0).any():
                raise LT3DError(f"ensemble: weights must be positive numbers, one per table, got {self.weights!r}")
        if not self.soft_nms_sigma > 0:
            raise LT3DError(f"ensemble: soft_nms_sigma must be > 0, got {self.soft_nms_sigma}")
        if self.max_per_sample is not None and (
            isinstance(self.max_per_sample, bool)
            or not isinstance(self.max_per_sample, (int, np.integer))
            or self.max_per_sample < 1
        ):
            raise LT3DError(
                f"ensemble: max_per_sample must be a whole number >= 1 or None, got {self.max_per_sample!r}"
            )

    def needs(self) -> tuple[tuple[str, ...], ...]:
        return (("others",),)  # the other detectors' (or seeds', flips') tables to fuse with

    def __call__(self, lidar: Table, evidence: Evidence) -> StageResult:
        self.check_evidence(evidence)
        return self.ensemble([lidar, *evidence.others])

    def ensemble(self, tables: Sequence[Table]) -> StageResult:
        tables = list(tables)
        if len(tables) < 2:
            raise LT3DError("ensemble: give at least two tables to fuse")
        for i, t in enumerate(tables):
            check_lidar(t, self.name)
            if t.kind is not TableKind.BOXES3D:
                raise LT3DError(f"ensemble: table {i + 1} is a {t.kind.value} table, not boxes3d")
        frames = {t.frame for t in tables if t.frame is not None}
        taxonomies = {t.taxonomy for t in tables if t.taxonomy is not None}
        if len(frames) > 1:
            raise LT3DError(f"ensemble: the tables are in different frames ({', '.join(f.value for f in frames)})")
        if len(taxonomies) > 1:
            raise LT3DError(f"ensemble: the tables are in different taxonomies ({', '.join(sorted(taxonomies))})")
        weights = np.ones(len(tables)) if self.weights is None else np.asarray(self.weights, dtype=np.float64)
        if len(weights) != len(tables):
            raise LT3DError(f"ensemble: {len(weights)} weight(s) for {len(tables)} tables")
        pool = _pool(tables, self.skip_score)
        if self.method == "wbf":
            rows, clipped = self._wbf(pool, weights)
        else:
            rows, clipped = self._nms(pool, weights), 0
        out = _table(rows, pool, tables[0], pool["sample_names"])
        counts = {"fused": int(len(rows["score"])), "input": int(len(pool["score"]))}
        if self.max_per_sample is not None:
            keep = (
                rank_in_group(column_codes(out, "sample_token", pool["sample_names"]), out.col("score"))
                < self.max_per_sample
            )
            if not keep.all():
                out = out.filter(keep)
                counts["fused"], counts["capped"] = int(keep.sum()), int((~keep).sum())
        if clipped:
            counts["score_clipped_to_1"] = clipped
        summary = StageSummary(self.name, {"all": counts})
        return StageResult(self.stamp(out, *tables[1:]), (summary,))

    # --- weighted boxes fusion ------------------------------------------------------------------
    def _wbf(self, pool: Pool, weights: np.ndarray) -> tuple[Pool, int]:
        ws = pool["score"] * weights[pool["model"]]
        group = pool["sample"] if self.class_agnostic else pool["sample"] * (pool["label"].max() + 1) + pool["label"]
        order = np.lexsort((-ws, group))  # by group, then weighted score descending (stable)
        fused_rows, clipped = [], 0
        starts = np.r_[0, np.flatnonzero(group[order][1:] != group[order][:-1]) + 1, len(order)]
        total, n_models = weights.sum(), len(weights)
        for lo, hi in zip(starts[:-1], starts[1:]):
            members: list[list[int]] = []
            fused = np.zeros((0, len(BOX_COLUMNS)))
            for j in order[lo:hi]:
                if len(fused):
                    iou = rotated_iou_bev(_bev(pool, [j]), fused[:, [0, 1, 3, 4, 6]])[0]
                    best = int(np.argmax(iou))
                    if iou[best] > self.iou_threshold:
                        members[best].append(j)
                        fused[best] = _weighted_box(pool, members[best], ws)
                        continue
                members.append([j])
                fused = np.vstack([fused, _weighted_box(pool, [j], ws)])
            for k, member_list in enumerate(members):
                m = np.asarray(member_list)
                score, over = _fused_score(self.score, ws[m], weights, pool["model"][m], total, n_models)
                clipped += over
                label = pool["label"][m[0]]
                if self.class_agnostic:
                    sums = np.bincount(pool["label"][m], weights=ws[m])
                    label = int(np.argmax(sums))
                fused_rows.append((fused[k], score, label, m[0], len(m), len(np.unique(pool["model"][m]))))
        return _rows(fused_rows), clipped

    # --- NMS baselines --------------------------------------------------------------------------
    def _nms(self, pool: Pool, weights: np.ndarray) -> Pool:
        score = pool["score"] * weights[pool["model"]] / weights.sum()
        label = np.zeros(len(score), np.int64) if self.class_agnostic else pool["label"]
        out = []
        by_sample = np.argsort(pool["sample"], kind="stable")
        bounds = np.flatnonzero(np.diff(pool["sample"][by_sample])) + 1
        for idx in np.split(by_sample, bounds) if len(by_sample) else []:
            bev = _bev(pool, idx)
            if self.method == "nms":
                keep = nms_per_class(bev, score[idx], label[idx], self.iou_threshold)
                kept_scores = score[idx][keep]
            else:
                keep, kept_scores = _soft_nms(bev, score[idx], label[idx], self.soft_nms_sigma, self.soft_nms_min_score)
            for k, s in zip(keep, kept_scores):
                j = idx[k]
                box = np.array([pool[c][j] for c in BOX_COLUMNS])
                out.append((box, float(s), pool["label"][j], j, 1, 1))
        return _rows(out)


def _pool(tables: list[Table], skip_score: float) -> Pool:
    """Every table's boxes in one set of arrays, with the table (``model``) and row of each."""
    from lt3d.tables.table import column_codes

    samples = list(dict.fromkeys(s for t in tables for s in t.sample_list()))
    labels = sorted({str(v) for t in tables for v in np.asarray(t.col("label")).astype(str)})
    parts: dict[str, list[Any]] = {k: [] for k in (*BOX_COLUMNS, "score", "sample", "label", "model", "row")}
    pool: Pool
    for m, t in enumerate(tables):
        keep = np.asarray(t.col("score"), dtype=np.float64) >= skip_score
        rows = np.flatnonzero(keep)
        for c in BOX_COLUMNS:
            parts[c].append(np.asarray(t.col(c), dtype=np.float64)[rows])
        parts["score"].append(np.asarray(t.col("score"), dtype=np.float64)[rows])
        parts["sample"].append(column_codes(t, "sample_token", samples)[rows])
        parts["label"].append(column_codes(t, "label", labels)[rows])
        parts["model"].append(np.full(len(rows), m, np.int64))
        parts["row"].append(rows.astype(np.int64))
    pool = {k: np.concatenate(v) for k, v in parts.items()}
    pool["label_names"] = labels
    pool["sample_names"] = samples
    return pool


def _bev(pool: Pool, idx: np.ndarray | list[int]) -> np.ndarray:
    idx = np.asarray(idx)
    return np.stack([pool["x"][idx], pool["y"][idx], pool["length"][idx], pool["width"][idx], pool["yaw"][idx]], axis=1)


def _weighted_box(pool: Pool, members: list[int], ws: np.ndarray) -> np.ndarray:
    """The members' fused box (``BOX_COLUMNS``): means weighted by score x weight; the yaw a
    circular mean after aligning each yaw to the first (highest-weighted) member's modulo pi.
    """
    m = np.asarray(members)
    w = ws[m]
    out = np.empty(len(BOX_COLUMNS))
    for i, c in enumerate(("x", "y", "z", "length", "width", "height")):
        out[i] = np.sum(w * pool[c][m]) / np.sum(w)
    ref = pool["yaw"][m[0]]
    d = np.mod(pool["yaw"][m] - ref + np.pi, 2 * np.pi) - np.pi  # in [-pi, pi)
    d = np.where(d > np.pi / 2, d - np.pi, np.where(d < -np.pi / 2, d + np.pi, d))  # same footprint, turned
    out[6] = ref + np.arctan2(np.sum(w * np.sin(d)), np.sum(w * np.cos(d)))
    for i, c in ((7, "vx"), (8, "vy")):
        v = pool[c][m]
        has = np.isfinite(v)
        out[i] = np.sum(w[has] * v[has]) / np.sum(w[has]) if has.any() else np.nan
    return out


def _fused_score(
    rule: str, ws: np.ndarray, weights: np.ndarray, models: np.ndarray, total: float, n_models: int
) -> tuple[float, int]:
    """(score, 1 if WBF's own value exceeded 1 and was clipped else 0) of one cluster."""
    n = len(ws)
    if rule == "max":
        return float(ws.max() / weights.max()), 0
    cluster_weight = float(np.sum(weights[models]))
    if rule == "box-and-model-avg":
        present = weights[np.unique(models)].sum()
        return float(ws.sum() / cluster_weight * present / total), 0
    if rule == "absent-model-aware-avg":
        absent = total - weights[np.unique(models)].sum()
        return float(ws.sum() / (cluster_weight + absent)), 0
    value = float(ws.sum() / n * min(n_models, n) / total)
    return (1.0, 1) if value > 1.0 else (value, 0)


def _soft_nms(
    bev: np.ndarray, score: np.ndarray, label: np.ndarray, sigma: float, min_score: float
) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian soft-NMS within each class: repeatedly keep the highest score and decay the others
    of its class by exp(-IoU^2 / sigma); boxes below ``min_score`` are dropped. Returns (kept
    indices, their decayed scores), in the order kept.
    """
    score = score.astype(np.float64).copy()
    alive = np.ones(len(score), bool)
    keep, kept = [], []
    iou = rotated_iou_bev(bev, bev)
    same = label[:, None] == label[None, :]
    while alive.any():
        i = int(np.flatnonzero(alive)[np.argmax(score[alive])])
        keep.append(i)
        kept.append(score[i])
        alive[i] = False
        decay = np.exp(-(iou[i] ** 2) / sigma)
        score = np.where(alive & same[i], score * decay, score)
        alive &= ~(score < min_score)
    return np.asarray(keep, np.int64), np.asarray(kept)


def _rows(fused_rows: list[tuple[Any, ...]]) -> Pool:
    if not fused_rows:
        return {
            "box": np.zeros((0, len(BOX_COLUMNS))),
            "score": np.zeros(0),
            "label": np.zeros(0, np.int64),
            "ref": np.zeros(0, np.int64),
            "members": np.zeros(0, np.int64),
            "models": np.zeros(0, np.int64),
        }
    box, score, label, ref, members, models = zip(*fused_rows)
    return {
        "box": np.stack(box),
        "score": np.asarray(score),
        "label": np.asarray(label, np.int64),
        "ref": np.asarray(ref, np.int64),
        "members": np.asarray(members, np.int64),
        "models": np.asarray(models, np.int64),
    }


def _table(rows: Pool, pool: Pool, like: Table, samples: list[str]) -> Table:
    """The fused boxes as a Boxes3D table, by descending score within each sample."""
    labels = np.asarray(pool["label_names"], dtype=object)
    tokens = np.asarray(pool["sample_names"], dtype=object)
    ref = rows["ref"]
    order = np.lexsort((-rows["score"], pool["sample"][ref])) if len(ref) else np.zeros(0, np.int64)
    cols = {
        "sample_token": tokens[pool["sample"][ref][order]],
        "label": labels[rows["label"][order]],
        "score": rows["score"][order],
    }
    for i, c in enumerate(BOX_COLUMNS):
        cols[c] = rows["box"][order, i]
    cols["ensemble_members"] = pa.array(rows["members"][order], pa.int32())
    cols["ensemble_tables"] = pa.array(rows["models"][order], pa.int32())
    return table_from_columns(
        cols,
        TableKind.BOXES3D,
        frame=like.frame,
        taxonomy=like.taxonomy,
        provenance=like.provenance,
        samples=tuple(samples),
    )

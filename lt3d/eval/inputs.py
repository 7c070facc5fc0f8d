"""Turning GT / prediction tables into filtered numpy arrays: checks, ego distance, filters.

Everything the devkit does before matching happens here: the sample-set check, the 500-box rule,
label checks, the class-range cut (strict ``<``), the zero-point GT cut and the bike-rack cut,
applied to both sides as in ``nuscenes/eval/common/loaders.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from lt3d.errors import LT3DError, summarise_items
from lt3d.eval.config import EvalConfig
from lt3d.geometry import quat_to_matrix, quat_to_yaw
from lt3d.tables.schema import QUAT_WXYZ_COLS, Frame, TableKind
from lt3d.tables.table import (
    Table,
    column_codes,
    covered_samples,
    rank_in_group,
    sensor_points,
    table_quaternions,
    unique_strings,
)
from lt3d.tables.validate import raise_if_problems, validate_arrow


@dataclass(frozen=True)
class EvalBoxes:
    """Boxes of one side (GT or predictions) as arrays, rows grouped by sample.

    Attributes:
        sample: (N,) int64 index into the evaluated sample list.
        label: (N,) int32 index into the protocol's classes.
        xyz: (N,3) float64 centres, metres (frame of the tables).
        lwh: (N,3) float64 length, width, height, metres.
        yaw: (N,) float64 heading, radians (from the full quaternion when the table has one).
        vel: (N,2) float64 velocity, m/s (NaN unknown).
        attr: (N,) int64 attribute code into ``EvalInputs.attributes``, 0 for none.
        score: (N,) float64 confidence (GT: 0).
        order: (N,) int64 position in the devkit's box order (sample by sample), for score ties.
        ego_dist: (N,) float64 distance to the ego used by the range cut, metres.
        num_pts: (N,) int64 lidar+radar points (-1 unknown; predictions always -1).
        row: (N,) int64 the box's row in the table it came from.
    """

    sample: np.ndarray
    label: np.ndarray
    xyz: np.ndarray
    lwh: np.ndarray
    yaw: np.ndarray
    vel: np.ndarray
    attr: np.ndarray
    score: np.ndarray
    order: np.ndarray
    ego_dist: np.ndarray
    num_pts: np.ndarray
    row: np.ndarray

    def __len__(self) -> int:
        return len(self.sample)

    def subset(self, mask_or_index: np.ndarray) -> EvalBoxes:
        return EvalBoxes(**{k: getattr(self, k)[mask_or_index] for k in self.__dataclass_fields__})


@dataclass(frozen=True)
class EvalInputs:
    """Filtered GT and predictions plus the evaluated sample tokens.

    ``pred`` rows are in ranking order: by class, then score descending, ties by the higher
    devkit index first (the devkit's ``sorted(...)[::-1]``); GT rows are grouped by sample.
    Masks (range bins) keep both orders.
    """

    gt: EvalBoxes
    pred: EvalBoxes
    sample_tokens: tuple[str, ...]
    num_pred_input: int
    num_gt_input: int
    attributes: tuple[str, ...] = ("",)


def _ego_positions(frames: Table | None, sample_tokens: tuple[str, ...], table_frame: Frame | None) -> np.ndarray:
    """(S,3) ego translation per sample (zeros for ego-frame tables)."""
    if table_frame is Frame.EGO or frames is None:
        if table_frame is not Frame.EGO and frames is None:
            raise LT3DError("global-frame ground truth needs the Frames table (ego poses) for the range cut")
        return np.zeros((len(sample_tokens), 3))
    tokens = frames.col("sample_token").astype(str)
    index = {t: i for i, t in enumerate(tokens)}
    missing = [t for t in sample_tokens if t not in index]
    if missing:
        raise LT3DError(f"frames table lacks {len(missing)} GT sample(s): {summarise_items(missing)}")
    rows = np.array([index[t] for t in sample_tokens], dtype=np.int64)
    return np.stack([frames.col(c).astype(np.float64)[rows] for c in ("ego_x", "ego_y", "ego_z")], axis=1)


def gt_in_taxonomy(gt: Table, cfg: EvalConfig) -> Table:
    """GT in the protocol's taxonomy: as is, or remapped from a raw ``category`` column."""
    if gt.taxonomy == cfg.taxonomy.name or not gt.has("category"):
        return gt
    raw = gt.col("category").astype(str)
    mapped = np.array([cfg.taxonomy.category_map.get(c, "") for c in raw], dtype=object)
    keep = mapped != ""
    return replace(gt.filter(keep).with_column("label", mapped[keep].tolist()), taxonomy=cfg.taxonomy.name)


def _check_table(table: Table, cfg: EvalConfig, what: str, gt: bool) -> None:
    if table.kind is not TableKind.BOXES3D:
        raise LT3DError(f"{what}: expected a boxes3d table, got {table.kind.value}")
    _, problems = validate_arrow(table.data, TableKind.BOXES3D, what, cfg.taxonomy, gt=gt)
    raise_if_problems(problems, what)


@dataclass(frozen=True)
class _Located:
    """What the filters and the ranking need of every row of a table, before any row is dropped:
    (N,) sample code, label code, (N,3) float64 centre, ego distance, sensor points, float64 score
    (0 without a score column), and the row's position in the devkit's box order (rows grouped by
    sample in sample-list order, file order inside one).
    """

    sample: np.ndarray
    label: np.ndarray
    xyz: np.ndarray
    ego_dist: np.ndarray
    num_pts: np.ndarray
    score: np.ndarray
    devkit_index: np.ndarray


def _locate(table: Table, sample_tokens: tuple[str, ...], cfg: EvalConfig, ego_xyz: np.ndarray) -> _Located:
    n = len(table)
    sample = column_codes(table, "sample_token", sample_tokens)
    xyz = np.empty((n, 3))
    for i, c in enumerate(("x", "y", "z")):
        xyz[:, i] = table.col(c)
    delta = xyz - ego_xyz[sample] if n else xyz
    if cfg.taxonomy.range_metric == "bev":
        ego_dist = np.sqrt(delta[:, 0] * delta[:, 0] + delta[:, 1] * delta[:, 1])
    else:
        ego_dist = np.sqrt(np.sum(delta * delta, axis=1))
    if n and np.any(sample[1:] < sample[:-1]):
        devkit_index = np.empty(n, np.int64)
        devkit_index[np.argsort(sample, kind="stable")] = np.arange(n)
    else:  # already grouped by sample, as the files lt3d writes are
        devkit_index = np.arange(n, dtype=np.int64)
    score = table.col("score").astype(np.float64) if table.has("score") else np.zeros(n)
    return _Located(
        sample,
        column_codes(table, "label", cfg.class_names).astype(np.int32),
        xyz,
        ego_dist,
        sensor_points(table),
        score,
        devkit_index,
    )


def _gather(table: Table, located: _Located, rows: np.ndarray, attributes: tuple[str, ...]) -> EvalBoxes:
    """The EvalBoxes of ``rows`` (table row indices, in the order wanted), each field gathered once
    from the table's columns (the float32 columns are gathered before widening: half the bytes).
    """
    n = len(rows)

    def floats(columns: tuple[str, ...]) -> np.ndarray:
        out = np.empty((n, len(columns)))
        for i, c in enumerate(columns):
            out[:, i] = table.col(c)[rows]
        return out

    # The full quaternion when stored: its yaw is what the devkit computes, float32 yaw is not.
    if all(table.has(c) for c in QUAT_WXYZ_COLS):
        yaw = quat_to_yaw(floats(QUAT_WXYZ_COLS)) if n else np.zeros(0)
    else:
        yaw = table.col("yaw")[rows].astype(np.float64)
    attr = (
        np.maximum(column_codes(table, "attribute", attributes), 0)[rows]
        if table.has("attribute")
        else np.zeros(n, np.int64)
    )
    return EvalBoxes(
        sample=located.sample[rows],
        label=located.label[rows],
        xyz=located.xyz[rows],
        lwh=floats(("length", "width", "height")),
        yaw=yaw,
        vel=floats(("vx", "vy")),
        attr=attr,
        score=located.score[rows],
        order=located.devkit_index[rows],
        ego_dist=located.ego_dist[rows],
        num_pts=located.num_pts[rows],
        row=rows.astype(np.int64),
    )


def _in_bike_rack(boxes: _Located, racks: Table | None, sample_tokens: tuple[str, ...], cfg: EvalConfig) -> np.ndarray:
    """(N,) bool: bicycle/motorcycle centre inside a bike-rack box of its sample (3D, rack rotation)."""
    flagged = np.zeros(len(boxes.sample), dtype=bool)
    cycle_classes = [cfg.taxonomy.index(c) for c in ("bicycle", "motorcycle") if c in cfg.class_names]
    if racks is None or len(racks) == 0 or not cycle_classes or not cfg.bike_rack_filter:
        return flagged
    rack_sample = column_codes(racks, "sample_token", sample_tokens)
    rack_xyz = np.stack([racks.col(c).astype(np.float64) for c in ("x", "y", "z")], axis=1)
    rack_rot = quat_to_matrix(table_quaternions(racks))
    rack_half = np.stack([racks.col(c).astype(np.float64) for c in ("length", "width", "height")], axis=1) / 2
    candidates = np.flatnonzero(np.isin(boxes.label, cycle_classes))
    cand_order = np.argsort(boxes.sample[candidates], kind="stable")
    candidates = candidates[cand_order]
    cand_samples = boxes.sample[candidates]
    lo = np.searchsorted(cand_samples, rack_sample, side="left")
    hi = np.searchsorted(cand_samples, rack_sample, side="right")
    for r in range(len(racks)):
        if rack_sample[r] < 0 or lo[r] == hi[r]:
            continue
        idx = candidates[lo[r] : hi[r]]
        local = (boxes.xyz[idx] - rack_xyz[r]) @ rack_rot[r]  # rows: coordinates in the rack frame
        flagged[idx] |= np.all(np.abs(local) <= rack_half[r], axis=1)
    return flagged


def _limit_boxes(pred: Table, cfg: EvalConfig, policy: str) -> Table:
    limit = cfg.max_boxes_per_sample
    if limit is None or len(pred) == 0:
        return pred
    uniq = unique_strings(pred, "sample_token")
    inverse = column_codes(pred, "sample_token", uniq)
    counts = np.bincount(inverse, minlength=len(uniq))
    over = counts > limit
    if not over.any():
        return pred
    if policy == "error":
        names = [f"{uniq[i]} ({counts[i]} boxes)" for i in np.flatnonzero(over)]
        raise LT3DError(
            f"{int(over.sum())} sample(s) have more than {limit} predicted boxes: {summarise_items(names)}; "
            "pass `max_boxes_policy='truncate'` to keep the top-scoring ones"
        )
    if policy != "truncate":
        raise LT3DError(f"unknown max-boxes policy '{policy}' (error or truncate)")
    return pred.filter(rank_in_group(inverse, pred.col("score")) < limit)


def ranking(located: _Located, keep: np.ndarray) -> np.ndarray:
    """The kept rows by class, then score descending, ties by the higher devkit index first (the
    devkit's ``sorted(...)[::-1]``).

    Two stable sorts instead of a three-key lexsort: the rows in descending devkit index, then by
    score, then by class as int16 (numpy's stable sort of 16-bit keys is a radix sort).
    """
    rows = np.flatnonzero(keep)[::-1]
    index = located.devkit_index[rows]
    if np.any(index[1:] > index[:-1]):  # not grouped by sample: put them in descending devkit order
        rows = rows[np.argsort(-index, kind="stable")]
    rows = rows[np.argsort(-located.score[rows], kind="stable")]
    label = located.label[rows]
    key = label.astype(np.int16) if len(label) and int(label.max()) < 2**15 else label
    return rows[np.argsort(key, kind="stable")]


def prepare_inputs(
    gt: Table,
    pred: Table,
    cfg: EvalConfig,
    frames: Table | None = None,
    bike_racks: Table | None = None,
    *,
    allow_missing_samples: bool = False,
    max_boxes_policy: str = "error",
) -> EvalInputs:
    """Check and filter GT and predictions for one protocol.

    Raises:
        LT3DError: samples missing from / extra in the predictions, too many boxes in a sample,
            labels outside the protocol's taxonomy, NaN coordinates, a frame mismatch.
    """
    gt = gt_in_taxonomy(gt, cfg)
    _check_table(gt, cfg, "ground truth", gt=True)
    _check_table(pred, cfg, "predictions", gt=False)
    if gt.frame is not None and pred.frame is not None and gt.frame is not pred.frame:
        raise LT3DError(
            f"ground truth is in the {gt.frame.value} frame but predictions in the {pred.frame.value} frame"
        )
    sample_tokens = tuple(frames.col("sample_token").astype(str)) if frames is not None else gt.sample_list()
    sample_set = set(sample_tokens)
    stray_gt = sorted(set(covered_samples(gt)) - sample_set)
    if stray_gt:
        raise LT3DError(f"{len(stray_gt)} GT sample(s) are not in the frames table: {summarise_items(stray_gt)}")
    pred_samples = covered_samples(pred)
    extra = [t for t in pred_samples if t not in sample_set]
    if extra:
        raise LT3DError(
            f"{len(extra)} sample(s) in the predictions are not in the ground truth: {summarise_items(extra)}"
        )
    pred_set = set(pred_samples)
    missing = [t for t in sample_tokens if t not in pred_set]
    if missing and not allow_missing_samples:
        raise LT3DError(
            f"{len(missing)} GT sample(s) are missing from the predictions: {summarise_items(missing)}; "
            "pass `allow_missing_samples=True` to treat them as empty"
        )
    pred = _limit_boxes(pred, cfg, max_boxes_policy)
    # The devkit's prediction order follows the results file: samples in the predictions' order.
    pred_order = list(pred_samples) + [t for t in sample_tokens if t not in pred_set]
    sample_tokens_ordered = tuple(pred_order)
    ego_xyz = _ego_positions(frames, sample_tokens_ordered, gt.frame)
    attributes = (
        "",
        *sorted({a for t in (gt, pred) if t.has("attribute") for a in unique_strings(t, "attribute")} - {""}),
    )
    gt_at, pred_at = (_locate(t, sample_tokens_ordered, cfg, ego_xyz) for t in (gt, pred))
    ranges = np.array([cfg.class_range_m[c] for c in cfg.class_names], dtype=np.float64)

    def keep(located: _Located, is_gt: bool) -> np.ndarray:
        mask = located.ego_dist < ranges[located.label]
        if is_gt and cfg.points_filter:
            mask &= located.num_pts != 0
        result: np.ndarray = mask & ~_in_bike_rack(located, bike_racks, sample_tokens_ordered, cfg)
        return result

    # Rows are chosen and ordered first, then every field gathered once in that order.
    gt_rows = np.empty(len(gt), np.int64)
    gt_rows[gt_at.devkit_index] = np.arange(len(gt))  # grouped by sample
    gt_rows = gt_rows[keep(gt_at, True)[gt_rows]]
    pred_rows = ranking(pred_at, keep(pred_at, False))
    return EvalInputs(
        gt=_gather(gt, gt_at, gt_rows, attributes),
        pred=_gather(pred, pred_at, pred_rows, attributes),
        sample_tokens=sample_tokens_ordered,
        num_pred_input=len(pred),
        num_gt_input=len(gt),
        attributes=attributes,
    )


def restrict_to_range_bin(inputs: EvalInputs, lo_m: float, hi_m: float) -> EvalInputs:
    """GT and predictions whose ego distance lies in [lo_m, hi_m) (both sides, as the range cut)."""

    def in_bin(b: EvalBoxes) -> np.ndarray:
        return (b.ego_dist >= lo_m) & (b.ego_dist < hi_m)

    return replace(inputs, gt=inputs.gt.subset(in_bin(inputs.gt)), pred=inputs.pred.subset(in_bin(inputs.pred)))

"""Argoverse 2 cuboid rows <-> Boxes3D tables (frame ``ego``): the column mapping that the AV2
dataset reader (``lt3d.data.av2``) and the AV2 file converter (``lt3d.convert.av2``) share.

AV2 rows are cuboids in the ego frame of their sweep: ``tx_m, ty_m, tz_m`` (geometric centre),
``length_m, width_m, height_m``, ``qw, qx, qy, qz``, ``score`` (detections), ``log_id``,
``timestamp_ns``, ``category``, optional ``num_interior_pts`` and ``track_uuid`` (annotations),
optional ``vx, vy``. The sample token is ``"{log_id}:{timestamp_ns}"``.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from lt3d.errors import LT3DError
from lt3d.geometry import quat_to_yaw
from lt3d.tables.schema import QUAT_WXYZ_COLS, Frame, TableKind
from lt3d.tables.table import Table, table_from_columns, table_quaternions
from lt3d.tables.validate import raise_if_problems, validate_arrow
from lt3d.taxonomy import load_taxonomy

AV2_CUBOID_COLS = ("tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m", "qw", "qx", "qy", "qz")


def sample_tokens(log_ids: np.ndarray, timestamps_ns: np.ndarray) -> np.ndarray:
    return np.char.add(np.char.add(np.asarray(log_ids, dtype=str), ":"), np.asarray(timestamps_ns).astype(str))


def av2_arrow_to_boxes(
    data: pa.Table, where: str, *, taxonomy: str = "av2", log_id: str | None = None, drop_unknown: bool = False
) -> Table:
    """Convert an AV2 cuboid Arrow table into a Boxes3D table.

    Args:
        data: AV2 columns (see module docstring).
        where: file name for error messages.
        taxonomy: taxonomy of ``category``.
        log_id: used when the table has no ``log_id`` column (a log's ``annotations.feather``).
        drop_unknown: drop categories outside the taxonomy (annotations have a few extra ones)
            instead of reporting them.
    """
    names = set(data.column_names)
    missing = [c for c in (*AV2_CUBOID_COLS, "timestamp_ns", "category") if c not in names]
    if "log_id" not in names and log_id is None:
        missing.append("log_id")
    if missing:
        raise LT3DError(f"{where}: missing AV2 column(s): {', '.join(missing)}")
    tax = load_taxonomy(taxonomy)
    category = np.asarray(data.column("category").to_pylist(), dtype=object)
    if drop_unknown:
        keep = np.isin(category.astype(str), np.asarray(tax.classes))
        data = data.filter(pa.array(keep))
        category = category[keep]

    def num(c: str) -> np.ndarray:
        result: np.ndarray = data.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
        return result

    logs = (
        np.asarray(data.column("log_id").to_pylist(), dtype=object)
        if "log_id" in names
        else np.full(data.num_rows, log_id, dtype=object)
    )
    ts = data.column("timestamp_ns").to_numpy(zero_copy_only=False).astype(np.int64)
    quat = np.stack([num(c) for c in QUAT_WXYZ_COLS], axis=1)
    cols = {
        "sample_token": sample_tokens(logs, ts).astype(object),
        "label": category,
        "x": num("tx_m"),
        "y": num("ty_m"),
        "z": num("tz_m"),
        "length": num("length_m"),
        "width": num("width_m"),
        "height": num("height_m"),
        "yaw": quat_to_yaw(quat) if len(quat) else np.zeros(0),
        "vx": num("vx") if "vx" in names else np.full(data.num_rows, np.nan),
        "vy": num("vy") if "vy" in names else np.full(data.num_rows, np.nan),
        **{c: quat[:, i] for i, c in enumerate(QUAT_WXYZ_COLS)},
        "log_id": logs,
        "timestamp_ns": ts,
    }
    gt = "score" not in names
    if not gt:
        cols["score"] = num("score")
    if "num_interior_pts" in names:
        cols["num_lidar_pts"] = data.column("num_interior_pts").to_numpy(zero_copy_only=False).astype(np.int32)
    if "track_uuid" in names:
        cols["instance"] = np.asarray(data.column("track_uuid").to_pylist(), dtype=object)
    table = table_from_columns(
        cols,
        TableKind.BOXES3D,
        frame=Frame.EGO,
        taxonomy=taxonomy,
        provenance=({"tool": "convert", "from": "av2", "source": where},),
    )
    checked, problems = validate_arrow(table.data, TableKind.BOXES3D, where, tax, gt=gt)
    raise_if_problems(problems, where)
    return Table(checked, table.kind, table.frame, table.taxonomy, table.provenance)


def boxes_to_av2_arrow(table: Table) -> pa.Table:
    """A Boxes3D table (frame ego) -> AV2 columns (l/w/h order, quaternion, log_id, timestamp_ns)."""
    if table.frame is not Frame.EGO:
        raise LT3DError(
            "AV2 tables are in the ego frame; this table is in the "
            f"{table.frame.value if table.frame else 'undeclared'} frame"
        )
    tokens = table.col("sample_token").astype(str)
    if len(tokens) and not all(":" in t for t in tokens[:1000]):
        raise LT3DError("AV2 export needs sample tokens of the form '{log_id}:{timestamp_ns}'")
    split = np.char.rpartition(tokens, ":") if len(tokens) else np.zeros((0, 3), dtype=str)
    quat = table_quaternions(table)
    cols: dict[str, object] = {
        "tx_m": table.col("x").astype(np.float64),
        "ty_m": table.col("y").astype(np.float64),
        "tz_m": table.col("z").astype(np.float64),
        "length_m": table.col("length").astype(np.float64),
        "width_m": table.col("width").astype(np.float64),
        "height_m": table.col("height").astype(np.float64),
        **{c: quat[:, i] for i, c in enumerate(QUAT_WXYZ_COLS)},
    }
    if table.has("score"):
        cols["score"] = table.col("score").astype(np.float64)
    cols["log_id"] = pa.array(split[:, 0].tolist(), pa.string())
    cols["timestamp_ns"] = pa.array(split[:, 2].astype(np.int64))
    cols["category"] = pa.array(table.col("label").tolist(), pa.string())
    cols["vx"] = table.col("vx").astype(np.float64)
    cols["vy"] = table.col("vy").astype(np.float64)
    if table.has("num_lidar_pts"):
        cols["num_interior_pts"] = table.col("num_lidar_pts").astype(np.int64)
    if table.has("instance"):
        cols["track_uuid"] = pa.array(table.col("instance").tolist(), pa.string())
    return pa.table(cols)

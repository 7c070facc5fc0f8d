"""What the AV2 region of interest needs from each log's ``map/``: the drivable-area polygons of
the log map archive (``log_map_archive_*.json``), in city coordinates.

Stored in a GT_DIR as ``roi.parquet``: one row a polygon vertex (``log_id``, ``polygon``, ``vertex``,
``x``, ``y`` in metres, city frame). The raster av2 builds from them is made at evaluation time
(``lt3d.eval.av2_roi``); the sweeps' ``city_SE3_egovehicle`` poses are already in ``frames.parquet``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from lt3d.errors import LT3DError

ROI_FILE = "roi.parquet"
ROI_SCHEMA = pa.schema(
    [("log_id", pa.string()), ("polygon", pa.int32()), ("vertex", pa.int32()), ("x", pa.float64()), ("y", pa.float64())]
)


def drivable_area_polygons(log_dir: Path) -> list[np.ndarray] | None:
    """The (N, 2) city-frame vertices of every drivable area of one log, in the archive's order;
    None when the log has no map archive.
    """
    archives = sorted((log_dir / "map").glob("log_map_archive_*.json"))
    if not archives:
        return None
    try:
        doc = json.loads(archives[0].read_text())
        areas = doc["drivable_areas"].values()
        return [np.array([[v["x"], v["y"]] for v in area["area_boundary"]], dtype=np.float64) for area in areas]
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise LT3DError(f"{archives[0]}: not a readable AV2 log map archive ({exc})") from None


def roi_table(polygons_by_log: dict[str, list[np.ndarray]]) -> pa.Table:
    """The ``roi.parquet`` table of each log's drivable-area polygons."""
    cols: dict[str, list[Any]] = {name: [] for name in ROI_SCHEMA.names}
    for log_id, polygons in polygons_by_log.items():
        for p, poly in enumerate(polygons):
            n = len(poly)
            cols["log_id"] += [log_id] * n
            cols["polygon"] += [p] * n
            cols["vertex"] += list(range(n))
            cols["x"] += poly[:, 0].tolist()
            cols["y"] += poly[:, 1].tolist()
    return pa.table(cols, schema=ROI_SCHEMA)


def polygons_from_table(table: pa.Table, where: str = ROI_FILE) -> dict[str, list[np.ndarray]]:
    """Log id -> its polygons (vertices in order) from a ``roi.parquet`` table."""
    missing = [c for c in ROI_SCHEMA.names if c not in table.column_names]
    if missing:
        raise LT3DError(f"{where}: missing column(s) {', '.join(missing)} (expected {', '.join(ROI_SCHEMA.names)})")
    logs = np.asarray(table.column("log_id").to_pylist(), dtype=object)
    poly = table.column("polygon").to_numpy()
    vertex = table.column("vertex").to_numpy()
    xy = np.stack([table.column("x").to_numpy(), table.column("y").to_numpy()], axis=1)
    if not np.isfinite(xy).all():
        raise LT3DError(f"{where}: a vertex coordinate is NaN or infinite")
    out: dict[str, list[np.ndarray]] = {}
    order = np.lexsort((vertex, poly, logs))
    keys = list(zip(logs[order], poly[order]))
    start = 0
    for i in range(1, len(order) + 1):
        if i == len(order) or keys[i] != keys[start]:
            out.setdefault(str(keys[start][0]), []).append(xy[order[start:i]])
            start = i
    return out

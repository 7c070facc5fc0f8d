"""The AV2 region of interest's stored form: ``roi.parquet`` in a GT_DIR, one row a vertex of a
log's drivable-area polygon (``log_id``, ``polygon``, ``vertex``, ``x``, ``y`` in metres, city
frame). ``lt3d.data.av2_map`` reads the polygons from a log's map archive; the raster av2 builds
from them is made at evaluation time (``lt3d.eval.av2_roi``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from lt3d.errors import LT3DError

ROI_FILE = "roi.parquet"
ROI_SCHEMA = pa.schema(
    [("log_id", pa.string()), ("polygon", pa.int32()), ("vertex", pa.int32()), ("x", pa.float64()), ("y", pa.float64())]
)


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

"""What the AV2 region of interest needs from each log's ``map/``: the drivable-area polygons of
the log map archive (``log_map_archive_*.json``), in city coordinates.

Stored in a GT_DIR as ``roi.parquet`` (``lt3d.tables.roi``); the sweeps' ``city_SE3_egovehicle``
poses are already in ``frames.parquet``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lt3d.errors import LT3DError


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

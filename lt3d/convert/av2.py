"""Argoverse 2 detection/annotation files (feather or CSV) <-> Boxes3D tables (frame ``ego``).

The column mapping is ``lt3d.data.av2_cuboids`` (shared with the AV2 dataset reader); this module
reads and writes the files.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.feather as feather

from lt3d.data.av2_cuboids import av2_arrow_to_boxes, boxes_to_av2_arrow
from lt3d.errors import LT3DError
from lt3d.files import atomic_write_bytes
from lt3d.tables.table import Table


def _read_any(path: Path) -> pa.Table:
    if not path.is_file():
        raise LT3DError(f"{path}: no such file")
    try:
        if path.suffix.lower() == ".csv":
            return pacsv.read_csv(path)
        return feather.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise LT3DError(f"{path}: not a readable {path.suffix} file ({str(exc).splitlines()[0]})") from None


def read_av2_boxes(path: str | Path, *, taxonomy: str = "av2", drop_unknown: bool = False) -> Table:
    """Read AV2 detections or annotations (feather/CSV). A log's ``annotations.feather`` without a
    ``log_id`` column takes the log id from its folder name.
    """
    path = Path(path)
    data = _read_any(path)
    log_id = None if "log_id" in data.column_names else path.parent.name
    return av2_arrow_to_boxes(data, str(path), taxonomy=taxonomy, log_id=log_id, drop_unknown=drop_unknown)


def write_av2_boxes(table: Table, path: str | Path) -> None:
    arrow = boxes_to_av2_arrow(table)
    path = Path(path)
    if path.suffix.lower() == ".csv":
        atomic_write_bytes(path, lambda tmp: pacsv.write_csv(arrow, tmp))
    else:
        atomic_write_bytes(path, lambda tmp: feather.write_feather(arrow, tmp))

"""2D image detections -> Boxes2D tables.

Two inputs: a CSV with columns ``sample_token, camera, label|class_id, score, x1, y1, x2, y2``, or a
folder of per-image text files ``<sample_token>@<CAMERA>.txt`` whose lines are
``class_id x1 y1 x2 y2 score`` (the lt3d-lf layout; ``class_id`` indexes the taxonomy's classes).
Pixels are those of the camera's full-resolution image, x right, y down.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from lt3d.errors import LT3DError
from lt3d.tables.schema import TableKind
from lt3d.tables.table import Table, table_from_columns
from lt3d.tables.validate import raise_if_problems, validate_arrow
from lt3d.taxonomy import load_taxonomy


def finish_boxes2d(columns: dict[str, Any], where: str, taxonomy: str) -> Table:
    table = table_from_columns(
        columns, TableKind.BOXES2D, taxonomy=taxonomy, provenance=({"tool": "convert", "from": "2d", "source": where},)
    )
    data, problems = validate_arrow(table.data, TableKind.BOXES2D, where, load_taxonomy(taxonomy))
    raise_if_problems(problems, where)
    return Table(data, table.kind, None, taxonomy, table.provenance)


def labels_from_ids(ids: np.ndarray, taxonomy: str, where: str) -> np.ndarray:
    classes = np.asarray(load_taxonomy(taxonomy).classes, dtype=object)
    bad = (ids < 0) | (ids >= len(classes))
    if bad.any():
        raise LT3DError(f"{where}: class_id {int(ids[bad][0])} outside 0..{len(classes) - 1} of taxonomy '{taxonomy}'")
    result: np.ndarray = classes[ids]
    return result


def read_boxes2d_csv(path: str | Path, taxonomy: str = "nuscenes-lt3d") -> Table:
    path = Path(path)
    if not path.is_file():
        raise LT3DError(f"{path}: no such file")
    try:
        data = pacsv.read_csv(
            path,
            convert_options=pacsv.ConvertOptions(
                column_types={"sample_token": pa.string(), "camera": pa.string(), "label": pa.string()}
            ),
        )
    except (pa.ArrowException, OSError) as exc:
        raise LT3DError(f"{path}: not a readable CSV file ({str(exc).splitlines()[0]})") from None
    cols = {name: data.column(name) for name in data.column_names}
    if "label" not in cols and "class_id" in cols:
        ids = data.column("class_id").to_numpy(zero_copy_only=False).astype(np.int64)
        cols["label"] = pa.array(labels_from_ids(ids, taxonomy, str(path)).tolist(), pa.string())
        del cols["class_id"]
    missing = [c for c in ("sample_token", "camera", "label", "score", "x1", "y1", "x2", "y2") if c not in cols]
    if missing:
        raise LT3DError(f"{path}: missing column(s): {', '.join(missing)}")
    return finish_boxes2d(cols, str(path), taxonomy)


def read_boxes2d_txt_dir(folder: str | Path, taxonomy: str = "nuscenes-lt3d") -> Table:
    """Read every ``<sample_token>@<CAMERA>.txt`` in ``folder`` (sorted by file name)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise LT3DError(f"{folder}: not a folder of <sample_token>@<CAMERA>.txt files")
    tokens, cams, ids, boxes, scores = [], [], [], [], []
    for file in sorted(folder.glob("*.txt")):
        if "@" not in file.stem:
            raise LT3DError(f"{file}: name is not <sample_token>@<CAMERA>.txt")
        token, camera = file.stem.rsplit("@", 1)
        for lineno, line in enumerate(file.read_text().splitlines(), start=1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != 6:
                raise LT3DError(f"{file}:{lineno}: expected 'class_id x1 y1 x2 y2 score', got {len(parts)} fields")
            try:
                ids.append(int(parts[0]))
                boxes.append([float(v) for v in parts[1:5]])
                scores.append(float(parts[5]))
            except ValueError:
                raise LT3DError(f"{file}:{lineno}: non-numeric field in '{line.strip()}'") from None
            tokens.append(token)
            cams.append(camera)
    if not tokens and not any(folder.glob("*.txt")):
        raise LT3DError(f"{folder}: no <sample_token>@<CAMERA>.txt files")
    box_a = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    cols = {
        "sample_token": np.asarray(tokens, dtype=object),
        "camera": np.asarray(cams, dtype=object),
        "label": labels_from_ids(np.asarray(ids, dtype=np.int64), taxonomy, str(folder)),
        "score": np.asarray(scores, dtype=np.float64),
        **{c: box_a[:, i] for i, c in enumerate(("x1", "y1", "x2", "y2"))},
    }
    return finish_boxes2d(cols, str(folder), taxonomy)

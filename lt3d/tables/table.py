"""``Table``: a pyarrow table plus what its metadata says about it.

In the spirit of detectron2's ``Instances``: equal-length named columns, a mask or an index gives a
new table, inputs are never mutated, and rows are not iterated one by one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from lt3d.errors import LT3DError
from lt3d.tables.schema import (
    META_EXTRA,
    META_FRAME,
    META_KIND,
    META_PROVENANCE,
    META_SAMPLES,
    META_TAXONOMY,
    QUAT_WXYZ_COLS,
    REQUIRED_COLUMNS,
    Frame,
    TableKind,
)


@dataclass(frozen=True)
class Table:
    """A typed detection-toolkit table.

    Attributes:
        data: the Arrow table (required columns per ``kind``, extra columns preserved).
        kind: what a row is.
        frame: coordinate frame (Boxes3D only), else None.
        taxonomy: taxonomy name of the ``label`` column, or None for unlabelled kinds.
        provenance: one dict per tool/stage that produced the table, oldest first.
        samples: every sample the table covers, in order, including samples with no rows; None
            when unknown (then the distinct ``sample_token`` values are the samples).
        extra: free-form metadata carried along (e.g. the nuScenes results ``meta`` block).
    """

    data: pa.Table
    kind: TableKind
    frame: Frame | None = None
    taxonomy: str | None = None
    provenance: tuple[dict[str, Any], ...] = ()
    samples: tuple[str, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return self.data.num_rows

    def __iter__(self):  # noqa: D105 - deliberate: tables are processed column-wise
        raise TypeError("Table rows are not iterated; use column arrays (table.col('x')) instead")

    @property
    def columns(self) -> list[str]:
        return list(self.data.column_names)

    def col(self, name: str) -> np.ndarray:
        """One column as a numpy array (strings as an object array; nulls as None / NaN)."""
        column = self.data.column(name)
        if pa.types.is_dictionary(column.type):
            column = column.cast(column.type.value_type)
        if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
            return np.asarray(column.to_pylist(), dtype=object)
        if column.null_count and (pa.types.is_floating(column.type)):
            return column.to_numpy(zero_copy_only=False)
        return column.to_numpy()

    def has(self, name: str) -> bool:
        return name in self.data.column_names

    def sample_list(self) -> tuple[str, ...]:
        """The declared samples, or the distinct sample tokens in first-appearance order."""
        if self.samples is not None:
            return self.samples
        if not self.has("sample_token"):
            return ()
        return tuple(dict.fromkeys(self.data.column("sample_token").to_pylist()))

    def filter(self, mask: np.ndarray) -> Table:
        """Rows where ``mask`` is true; every column kept, samples list unchanged."""
        return replace(self, data=self.data.filter(pa.array(np.asarray(mask, dtype=bool))))

    def take(self, indices: np.ndarray) -> Table:
        return replace(self, data=self.data.take(pa.array(np.asarray(indices, dtype=np.int64))))

    def with_column(self, name: str, values: np.ndarray | pa.Array) -> Table:
        """Replace (keeping its position and type) or append a column."""
        names = self.data.column_names
        if name in names:
            old_type = self.data.schema.field(name).type
            arr = pa.array(values).cast(old_type) if not isinstance(values, pa.Array) else values.cast(old_type)
            return replace(self, data=self.data.set_column(names.index(name), name, arr))
        return replace(self, data=self.data.append_column(name, pa.array(values)))

    def with_provenance(self, entry: dict[str, Any]) -> Table:
        return replace(self, provenance=(*self.provenance, entry))

    def metadata(self) -> dict[bytes, bytes]:
        meta = {META_KIND: self.kind.value.encode(), META_PROVENANCE: json.dumps(list(self.provenance)).encode()}
        if self.frame is not None:
            meta[META_FRAME] = self.frame.value.encode()
        if self.taxonomy is not None:
            meta[META_TAXONOMY] = self.taxonomy.encode()
        if self.samples is not None:
            meta[META_SAMPLES] = json.dumps(list(self.samples)).encode()
        if self.extra:
            meta[META_EXTRA] = json.dumps(self.extra).encode()
        return meta

    def to_arrow(self) -> pa.Table:
        """The Arrow table with the lt3d metadata attached (dictionary-encoded strings decoded)."""
        existing = dict(self.data.schema.metadata or {})
        existing.update(self.metadata())
        return plain_strings(self.data).replace_schema_metadata(existing)

    def to_pandas(self):
        """The rows as a pandas DataFrame (pandas is optional; metadata stays on the Table)."""
        try:
            import pandas  # noqa: F401
        except ImportError:
            raise LT3DError("Table.to_pandas needs pandas (pip install pandas)") from None
        return self.data.to_pandas()

    @classmethod
    def from_pandas(cls, frame, kind: TableKind, **metadata) -> Table:
        """A validated table from a pandas DataFrame with the schema's columns (``metadata``:
        frame, taxonomy, provenance, samples as for ``table_from_columns``)."""
        from lt3d.tables.validate import raise_if_problems, validate_arrow
        from lt3d.taxonomy import load_taxonomy

        columns = {c: frame[c].to_numpy() for c in frame.columns}
        table = table_from_columns(columns, kind, **metadata)
        tax = load_taxonomy(table.taxonomy) if table.taxonomy else None
        data, problems = validate_arrow(table.data, kind, "DataFrame", tax)
        raise_if_problems(problems, "DataFrame")
        return replace(table, data=data)

    @staticmethod
    def concat(tables: list[Table]) -> Table:
        """Rows of several tables of the same kind/frame/taxonomy, in order."""
        if not tables:
            raise ValueError("Table.concat needs at least one table")
        first = tables[0]
        data = pa.concat_tables([plain_strings(t.data) for t in tables], promote_options="default")
        samples = None
        if all(t.samples is not None for t in tables):
            samples = tuple(dict.fromkeys(s for t in tables for s in t.samples))  # type: ignore[union-attr]
        return replace(first, data=data, samples=samples)


def table_from_columns(
    columns: dict[str, Any],
    kind: TableKind,
    *,
    frame: Frame | None = None,
    taxonomy: str | None = None,
    provenance: tuple[dict[str, Any], ...] = (),
    samples: tuple[str, ...] | None = None,
    extra: dict[str, Any] | None = None,
) -> Table:
    """Build a Table from numpy/list columns, casting the required columns to their schema types."""
    required = REQUIRED_COLUMNS[kind]
    arrays = {}
    for name, values in columns.items():
        arr = values if isinstance(values, (pa.Array, pa.ChunkedArray)) else pa.array(
            values.tolist() if isinstance(values, np.ndarray) and values.dtype == object else values
        )
        if name in required:
            arr = arr.cast(required[name])
        arrays[name] = arr
    data = pa.table(arrays) if arrays else pa.table({n: pa.array([], t) for n, t in required.items()})
    return Table(data, kind, frame, taxonomy, provenance, samples, dict(extra or {}))


def plain_strings(data: pa.Table) -> pa.Table:
    """``data`` with dictionary-encoded columns decoded to their value type (as they are written:
    files keep the schema's plain string columns)."""
    for i, f in enumerate(data.schema):
        if pa.types.is_dictionary(f.type):
            data = data.set_column(i, f.name, data.column(i).cast(f.type.value_type))
    return data


def string_codes(column: pa.ChunkedArray, values: list[str] | tuple[str, ...]) -> np.ndarray:
    """(N,) int64 index of each row's string in ``values`` (-1 if absent or null). A dictionary-
    encoded column is looked up once per distinct value of each chunk, its rows by their codes."""
    value_set = pa.array(list(values), pa.string())
    if not pa.types.is_dictionary(column.type):
        return pc.fill_null(pc.index_in(column, value_set=value_set), -1).to_numpy(
            zero_copy_only=False).astype(np.int64)
    out = np.empty(len(column), np.int64)
    start = 0
    for chunk in column.chunks:
        stop = start + len(chunk)
        of_value = pc.fill_null(pc.index_in(chunk.dictionary, value_set=value_set), -1).to_numpy(
            zero_copy_only=False).astype(np.int64)
        if not len(of_value):
            out[start:stop] = -1
        else:
            # Null rows take code 0 here and -1 below; the indices stay int32, read without a copy.
            indices = chunk.indices if not chunk.null_count else pc.fill_null(chunk.indices, 0)
            np.take(of_value, indices.to_numpy(zero_copy_only=False), out=out[start:stop])
            if chunk.null_count:
                out[start:stop][np.asarray(chunk.is_null())] = -1
        start = stop
    return out


def column_codes(table: Table, column: str, values: list[str] | tuple[str, ...]) -> np.ndarray:
    """(N,) int64 index of each row's string value in ``values`` (-1 if absent or null); Arrow-fast."""
    return string_codes(table.data.column(column), values)


def unique_strings(table: Table, column: str) -> list[str]:
    """Distinct non-null values of a string column in first-appearance order."""
    return [v for v in pc.unique(table.data.column(column)).to_pylist() if v is not None]


def table_quaternions(table: Table) -> np.ndarray:
    """(N,4) box rotations (w, x, y, z): the stored quaternion if the table has one, else from yaw."""
    from lt3d.geometry import yaw_to_quat

    if all(table.has(c) for c in QUAT_WXYZ_COLS):
        return np.stack([table.col(c).astype(np.float64) for c in QUAT_WXYZ_COLS], axis=1)
    return yaw_to_quat(table.col("yaw").astype(np.float64)).reshape(-1, 4)


def sensor_points(table: Table) -> np.ndarray:
    """(N,) int64 LiDAR + radar points of each box (a missing column or NaN counts 0; -1 for every
    row when the table has neither column: unknown)."""
    if not (table.has("num_lidar_pts") or table.has("num_radar_pts")):
        return np.full(len(table), -1, np.int64)
    points = np.zeros(len(table), np.int64)
    for c in ("num_lidar_pts", "num_radar_pts"):
        if table.has(c):
            points += np.nan_to_num(table.col(c).astype(np.float64), nan=0).astype(np.int64)
    return points

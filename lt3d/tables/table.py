"""``Table``: a pyarrow table plus what its metadata says about it.

In the spirit of detectron2's ``Instances``: equal-length named columns, a mask or an index gives a
new table, inputs are never mutated; code works on whole columns (iteration yields samples, not rows).
"""

from __future__ import annotations

import html
import json
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from lt3d.errors import LT3DError
from lt3d.tables.arrow import optional_module, plain_strings, string_codes
from lt3d.tables.metadata import TableMetadata, decode_metadata, metadata_from_dict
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
    infer_kind,
)
from lt3d.tables.validate import raise_if_problems, validate_arrow
from lt3d.taxonomy import infer_taxonomy, load_taxonomy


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

    ``len(t)`` is the number of rows, ``t["score"]`` a column as numpy (``col``), and iterating
    gives ``(sample_token, Table)`` per sample of ``sample_list()`` (samples without rows
    included). The Arrow PyCapsule stream (``__arrow_c_stream__``) hands the rows and the lt3d
    metadata to ``pa.table(t)``, ``pl.DataFrame(t)`` or DuckDB without a copy through pandas.
    """

    data: pa.Table
    kind: TableKind
    frame: Frame | None = None
    taxonomy: str | None = None
    provenance: tuple[dict[str, Any], ...] = ()
    samples: tuple[str, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.data.num_rows)

    def __getitem__(self, name: str) -> np.ndarray:
        if not isinstance(name, str):
            raise LT3DError(
                f"a Table is indexed by a column name (t['score']), not a {type(name).__name__}; "
                "use t.filter(mask) or t.take(indices) for rows"
            )
        if name not in self.data.column_names:
            raise LT3DError(f"the {self.kind.value} table has no column '{name}' (it has: {', '.join(self.columns)})")
        return self.col(name)

    def __iter__(self) -> Iterator[tuple[str, Table]]:
        """``(sample_token, rows of that sample)`` for each sample, in ``sample_list()`` order."""
        tokens = self.sample_list()
        if not self.has("sample_token"):
            raise LT3DError(f"a {self.kind.value} table without sample_token has no samples to iterate")
        codes = string_codes(self.data.column("sample_token"), tokens)
        order = np.argsort(codes, kind="stable")
        bounds = np.searchsorted(codes[order], np.arange(len(tokens) + 1))
        for i, token in enumerate(tokens):
            yield token, self.take(order[bounds[i] : bounds[i + 1]])

    def __repr__(self) -> str:
        return _table_repr(self)

    def _repr_html_(self) -> str:
        return _table_html(self)

    def __arrow_c_stream__(self, requested_schema: object | None = None) -> object:
        """The Arrow C stream of ``to_arrow()`` (rows plus lt3d schema metadata)."""
        return self.to_arrow().__arrow_c_stream__(requested_schema)

    @property
    def columns(self) -> list[str]:
        return list(self.data.column_names)

    @property
    def label_taxonomy(self) -> str:
        """The taxonomy of the ``label`` column; a table without labels has none to give."""
        if self.taxonomy is None:
            raise LT3DError(f"a {self.kind.value} table has no labels, so no taxonomy")
        return self.taxonomy

    def col(self, name: str) -> np.ndarray:
        """One column as a numpy array (strings as an object array; nulls as None / NaN)."""
        column = self.data.column(name)
        if pa.types.is_dictionary(column.type):
            column = column.cast(column.type.value_type)
        if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
            return np.asarray(column.to_pylist(), dtype=object)
        values: np.ndarray = (
            column.to_numpy(zero_copy_only=False)
            if column.null_count and pa.types.is_floating(column.type)
            else column.to_numpy()
        )
        return values

    def has(self, name: str) -> bool:
        return name in self.data.column_names

    def sample_list(self) -> tuple[str, ...]:
        """The declared samples, or the distinct sample tokens in first-appearance order."""
        if self.samples is not None:
            return self.samples
        if not self.has("sample_token"):
            return ()
        # Arrow's hash kernel keeps first-appearance order (a Python dict over to_pylist() did the
        # same at 10-100x the cost: 6.7 s of a val-scale report on a plain Parquet table).
        return tuple(pc.unique(self.data.column("sample_token")).to_pylist())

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

    def to_pandas(self) -> Any:
        """The rows as a pandas DataFrame; the lt3d metadata (kind, frame, taxonomy, provenance,
        samples, extra) rides in ``df.attrs['lt3d']``, which ``Table.from_pandas`` reads back.
        Needs pandas (``pip install 'lt3d-fuse[pandas]'``).
        """
        optional_module("pandas", "Table.to_pandas")
        frame = self.to_arrow().to_pandas()
        frame.attrs["lt3d"] = decode_metadata(self.metadata(), "table").as_dict()
        return frame

    def to_polars(self) -> Any:
        """The rows as a polars DataFrame (zero-copy through Arrow). Polars frames hold no
        metadata: keep the Table, or pass ``like=table`` to ``Table.from_polars`` to restore kind,
        frame, taxonomy, provenance and samples. Needs polars (``pip install 'lt3d-fuse[polars]'``).
        """
        pl = optional_module("polars", "Table.to_polars")
        return pl.from_arrow(self.to_arrow())

    @classmethod
    def from_arrow(
        cls,
        data: Any,
        kind: TableKind | None = None,
        *,
        where: str = "Arrow table",
        require_score: bool = False,
        taxonomy: str | None = None,
    ) -> Table:
        """A validated table from a ``pa.Table`` or any object with ``__arrow_c_stream__``
        (a polars or DuckDB result, another Table); its lt3d schema metadata, where present, says
        kind, frame, taxonomy, provenance and samples.

        Args:
            data: a ``pa.Table`` or an object with ``__arrow_c_stream__``.
            kind: expected kind; a table whose metadata names another kind is refused. Without
                metadata, ``kind`` (if given) says what it is, else it is inferred from the columns.
            where: named in error messages (a file path, "DataFrame").
            require_score: a Boxes3D table must have ``score`` (predictions).
            taxonomy: the labels' taxonomy (name or JSON file) for a table whose metadata names
                none (default: the built-in one that holds all its labels); a table declaring
                another one is refused.
        """
        if not isinstance(data, pa.Table):
            if not hasattr(data, "__arrow_c_stream__"):
                raise LT3DError(
                    f"{where}: Table.from_arrow needs a pyarrow Table or an object with the Arrow "
                    f"stream interface, not a {type(data).__name__}"
                )
            data = pa.table(data)
        return _validated(data, decode_metadata(data.schema.metadata, where), kind, where, require_score, taxonomy)

    @classmethod
    def from_pandas(cls, df: Any, /, kind: TableKind | None = None, **metadata: Any) -> Table:
        """A validated table from a pandas DataFrame with the schema's columns. The lt3d metadata
        ``to_pandas`` put in ``df.attrs['lt3d']`` is read back; ``kind`` and ``metadata``
        (frame, taxonomy, provenance, samples, extra) given here take precedence.
        """
        optional_module("pandas", "Table.from_pandas")
        import pandas as pd

        if not isinstance(df, pd.DataFrame):
            raise LT3DError(f"Table.from_pandas needs a pandas DataFrame, not a {type(df).__name__}")
        stored = metadata_from_dict(df.attrs.get("lt3d"), "DataFrame attrs")
        data = pa.Table.from_pandas(df, preserve_index=False)
        return _from_frame(data, stored, kind, metadata, "DataFrame")

    @classmethod
    def from_polars(
        cls, df: Any, /, kind: TableKind | None = None, *, like: Table | None = None, **metadata: Any
    ) -> Table:
        """A validated table from a polars DataFrame with the schema's columns; ``like`` (a Table)
        lends its kind, frame, taxonomy, provenance and samples, ``kind``/``metadata`` override.
        """
        pl = optional_module("polars", "Table.from_polars")
        if not isinstance(df, pl.DataFrame):
            raise LT3DError(f"Table.from_polars needs a polars DataFrame, not a {type(df).__name__}")
        stored = decode_metadata(like.metadata(), "like") if like is not None else TableMetadata()
        return _from_frame(df.to_arrow(), stored, kind, metadata, "polars DataFrame")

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


METADATA_FIELDS = ("frame", "taxonomy", "provenance", "samples", "extra")


def _from_frame(
    data: pa.Table, stored: TableMetadata, kind: TableKind | None, given: dict[str, Any], where: str
) -> Table:
    unknown = sorted(set(given) - set(METADATA_FIELDS))
    if unknown:
        raise LT3DError(f"{where}: unknown metadata {', '.join(unknown)} (expected: {', '.join(METADATA_FIELDS)})")
    frame = given.get("frame", stored.frame)
    merged = TableMetadata(
        kind=kind or stored.kind,
        frame=Frame(frame) if frame is not None else None,
        taxonomy=given.get("taxonomy", stored.taxonomy),
        provenance=tuple(given.get("provenance", stored.provenance)),
        samples=tuple(given["samples"]) if given.get("samples") is not None else stored.samples,
        extra=dict(given.get("extra", stored.extra)),
    )
    return _validated(data, merged, None, where, False, None)


def _validated(
    data: pa.Table, meta: TableMetadata, kind: TableKind | None, where: str, require_score: bool, taxonomy: str | None
) -> Table:
    """``data`` checked against its kind's schema and taxonomy, as ``read_parquet`` reads a file."""
    if meta.kind is not None:
        if kind is not None and meta.kind is not kind:
            raise LT3DError(f"{where}: is a {meta.kind.value} table, expected {kind.value}")
        kind = meta.kind
    if kind is None:
        kind = infer_kind(data.column_names, where)
    taxonomy_name = meta.taxonomy
    given = load_taxonomy(taxonomy) if taxonomy is not None else None
    if given is not None and taxonomy_name is not None and taxonomy_name not in (taxonomy, given.name):
        raise LT3DError(
            f"{where}: its labels are in taxonomy '{taxonomy_name}', not '{given.name}', the taxonomy "
            "expected here (asked for, or that of the table it is combined with; relabel with: lt3d-fuse "
            f"convert {Path(where).name} --to-taxonomy {given.name} -o ...)"
        )
    if meta.kind is None and kind in (TableKind.BOXES3D, TableKind.BOXES2D) and "label" in data.column_names:
        # A plain table (pandas, polars, another tool; lt3d's own tables say their kind and, where
        # they have one, their taxonomy): its labels must still be a taxonomy's, or 'Car' vs 'car'
        # would drop boxes silently downstream.
        if given is not None:
            taxonomy_name = str(taxonomy)  # as given: a custom taxonomy's file path loads again downstream
        elif taxonomy_name is None and data.num_rows:
            labels = pc.unique(data.column("label")).to_pylist()
            taxonomy_name = infer_taxonomy([x for x in labels if x is not None], where)
    try:
        tax = given if given is not None else load_taxonomy(taxonomy_name) if taxonomy_name else None
    except LT3DError as exc:
        raise LT3DError(f"{where}: lt3d metadata 'lt3d.taxonomy': {exc}") from None
    data, problems = validate_arrow(data, kind, where, tax, gt=not require_score)
    raise_if_problems(problems, where)
    return Table(
        data=data.replace_schema_metadata(None),
        kind=kind,
        frame=meta.frame,
        taxonomy=taxonomy_name,
        provenance=meta.provenance,
        samples=meta.samples,
        extra=meta.extra,
    )


REPR_COLUMNS = 6
REPR_ROWS = 3


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    text = str(value)
    return text if len(text) <= 14 else text[:12] + "…"


def _header(t: Table) -> str:
    parts = [t.kind.value]
    if t.frame is not None:
        parts.append(f"frame={t.frame.value}")
    if t.taxonomy is not None:
        parts.append(f"taxonomy={t.taxonomy}")
    samples = len(t.samples) if t.samples is not None else len(t.sample_list()) if len(t) <= 200_000 else "?"
    parts += [f"{len(t):,} rows", f"{samples} samples"]
    if t.provenance:
        parts.append("made by " + " > ".join(str(p.get("tool", p.get("stage", "?"))) for p in t.provenance[-3:]))
    return ", ".join(parts)


def _preview(t: Table) -> tuple[list[str], list[list[str]]]:
    names = t.columns[:REPR_COLUMNS]
    head = t.data.slice(0, REPR_ROWS).select(names)
    cols = [plain_strings(head).column(n).to_pylist() for n in names]
    return names, [[_cell(c[i]) for c in cols] for i in range(head.num_rows)]


def _table_repr(t: Table) -> str:
    """≤ ~1,000 characters whatever the table's size: kind and metadata, typed columns, a few rows."""
    types = [f"{f.name}: {f.type}" for f in t.data.schema]
    shown = ", ".join(types[:14]) + (f", … (+{len(types) - 14} more)" if len(types) > 14 else "")
    names, rows = _preview(t)
    widths = [max([len(n), *(len(r[i]) for r in rows)]) for i, n in enumerate(names)]  # an empty table too
    lines = [f"Table({_header(t)})", f"  columns: {shown}", "  " + "  ".join(n.ljust(w) for n, w in zip(names, widths))]
    lines += ["  " + "  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    if len(t) > len(rows):
        lines.append(f"  … {len(t) - len(rows):,} more rows")
    return "\n".join(lines)


def _table_html(t: Table) -> str:
    names, rows = _preview(t)
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in r) + "</tr>" for r in rows)
    more = f"<p>… {len(t) - len(rows):,} more rows; {len(t.columns)} columns</p>" if len(t) > len(rows) else ""
    return (
        f"<div><p><b>Table</b>({html.escape(_header(t))})</p>"
        f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{more}</div>"
    )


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
        arr = (
            values
            if isinstance(values, (pa.Array, pa.ChunkedArray))
            else pa.array(values.tolist() if isinstance(values, np.ndarray) and values.dtype == object else values)
        )
        if name in required:
            arr = arr.cast(required[name])
        arrays[name] = arr
    data = pa.table(arrays) if arrays else pa.table({n: pa.array([], t) for n, t in required.items()})
    return Table(data, kind, frame, taxonomy, provenance, samples, dict(extra or {}))


def rank_in_group(group: np.ndarray, score: np.ndarray) -> np.ndarray:
    """(N,) each row's rank among the rows of its group by descending score (0: the highest; equal
    scores: the earlier row first); ``group`` holds codes >= 0. ``rank < k`` keeps each group's k
    top-scoring rows.
    """
    group = np.asarray(group)
    order = np.lexsort((-np.asarray(score, dtype=np.float64), group))  # by group, then score descending
    counts = np.bincount(group, minlength=int(group.max()) + 1) if len(group) else np.zeros(0, np.int64)
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order)) - starts[group[order]]
    return rank


def column_codes(table: Table, column: str, values: list[str] | tuple[str, ...]) -> np.ndarray:
    """(N,) int64 index of each row's string value in ``values`` (-1 if absent or null); Arrow-fast."""
    return string_codes(table.data.column(column), values)


def unique_strings(table: Table, column: str) -> list[str]:
    """Distinct non-null values of a string column in first-appearance order."""
    return [v for v in pc.unique(table.data.column(column)).to_pylist() if v is not None]


def covered_samples(table: Table) -> tuple[str, ...]:
    """Every sample a table speaks for: its declared samples (``sample_list``; a detector declares
    the empty ones too), then any sample token among its rows that the list lacks, in
    first-appearance order.
    """
    return tuple(dict.fromkeys([*table.sample_list(), *unique_strings(table, "sample_token")]))


def table_quaternions(table: Table) -> np.ndarray:
    """(N,4) box rotations (w, x, y, z): the stored quaternion if the table has one, else from yaw."""
    from lt3d.geometry import yaw_to_quat

    if all(table.has(c) for c in QUAT_WXYZ_COLS):
        return np.stack([table.col(c).astype(np.float64) for c in QUAT_WXYZ_COLS], axis=1)
    return yaw_to_quat(table.col("yaw").astype(np.float64)).reshape(-1, 4)


def sensor_points(table: Table) -> np.ndarray:
    """(N,) int64 LiDAR + radar points of each box (a missing column or NaN counts 0; -1 for every
    row when the table has neither column: unknown).
    """
    if not (table.has("num_lidar_pts") or table.has("num_radar_pts")):
        return np.full(len(table), -1, np.int64)
    points = np.zeros(len(table), np.int64)
    for c in ("num_lidar_pts", "num_radar_pts"):
        if table.has(c):
            points += np.nan_to_num(table.col(c).astype(np.float64), nan=0).astype(np.int64)
    return points


def require_table(value: object, name: str, where: str, kind: TableKind | None = None, optional: bool = False) -> None:
    """An argument that must be a ``Table`` (of ``kind``): anything else is an LT3DError naming
    the argument and how to make one (``read_table``).
    """
    if value is None and optional:
        return
    if not isinstance(value, Table):
        raise LT3DError(
            f"{where}: {name} must be an lt3d Table (lt3d.read_table(path) reads one), not a {type(value).__name__}"
        )
    if kind is not None and value.kind is not kind:
        raise LT3DError(f"{where}: {name} must be a {kind.value} table, not {value.kind.value}")

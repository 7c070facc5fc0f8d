"""Reading and writing Parquet tables with their lt3d metadata (other formats: ``lt3d.convert.formats``)."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from lt3d.errors import LT3DError
from lt3d.files import atomic_write_bytes
from lt3d.tables.schema import TableKind
from lt3d.tables.table import Table


def read_parquet(
    path: str | Path,
    kind: TableKind | None = None,
    *,
    require_score: bool = False,
    taxonomy: str | None = None,
    dictionary_strings: bool = False,
) -> Table:
    """Read and validate a table written by lt3d (or any Parquet file with the schema's columns).

    Args:
        path: Parquet file.
        kind: expected kind; when the file's metadata names another kind that is an error. When
            the file has no lt3d metadata, ``kind`` (if given) says what it is, else it is inferred
            from the columns (``infer_kind``).
        require_score: a Boxes3D table must have ``score`` (predictions); by default it may be
            absent (ground truth omits it).
        taxonomy: the labels' taxonomy (name or JSON file) for a plain table (default: the built-in
            one that contains all its labels); a table declaring another one is refused.
        dictionary_strings: read the string columns (sample_token, label, ...) dictionary-encoded,
            as Parquet stores them: integer codes into each row group's distinct values instead of
            one Python-visible string per row. For code that only compares, groups and copies them
            (the fusion commands); ``Table.col`` decodes, and ``write_parquet`` writes them back as
            plain strings.

    Raises:
        LT3DError: unreadable/corrupt file, wrong kind, or any validation problem (all listed).
    """
    path = Path(path)
    if not path.is_file():
        raise LT3DError(f"{path}: no such file")
    try:
        # ParquetFile, not read_table: one file needs no pyarrow.dataset (read_table's route, an
        # extra import at every command's start).
        with pq.ParquetFile(path) as parquet:
            strings = (
                [f.name for f in parquet.schema_arrow if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)]
                if dictionary_strings
                else []
            )
            if not strings:
                data = parquet.read()
        if strings:
            with pq.ParquetFile(path, read_dictionary=strings) as parquet:
                data = parquet.read()
    except (pa.ArrowException, OSError) as exc:
        raise LT3DError(f"{path}: not a readable Parquet file ({str(exc).splitlines()[0]})") from None
    return Table.from_arrow(data, kind, where=str(path), require_score=require_score, taxonomy=taxonomy)


def write_parquet(table: Table, path: str | Path) -> None:
    """Write a table with its metadata, atomically."""
    arrow = table.to_arrow()
    atomic_write_bytes(path, lambda tmp: pq.write_table(arrow, tmp))

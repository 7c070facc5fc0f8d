"""Reading and writing tables: Parquet with lt3d metadata, atomic writes, format dispatch."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from lt3d.errors import LT3DError
from lt3d.tables.schema import (
    META_EXTRA,
    META_FRAME,
    META_KIND,
    META_PROVENANCE,
    META_SAMPLES,
    META_TAXONOMY,
    Frame,
    TableKind,
    infer_kind,
)
from lt3d.tables.table import Table
from lt3d.tables.validate import raise_if_problems, validate_arrow
from lt3d.taxonomy import infer_taxonomy, load_taxonomy

PARQUET_SUFFIXES = (".parquet", ".pq")


def _decode(meta: dict[bytes, bytes], key: bytes, where: Path) -> str | None:
    value = meta.get(key)
    if value is None:
        return None
    try:
        return value.decode()
    except UnicodeDecodeError:
        raise LT3DError(f"{where}: corrupt lt3d metadata '{key.decode()}' (not UTF-8)") from None


def _decode_json(meta: dict[bytes, bytes], key: bytes, where: Path, expected: type, default):
    """A JSON metadata value of the ``expected`` type; a corrupt one is an error naming the key."""
    text = _decode(meta, key, where)
    if text is None:
        return default
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LT3DError(f"{where}: corrupt lt3d metadata '{key.decode()}' (not JSON: {exc.msg})") from None
    if not isinstance(value, expected):
        raise LT3DError(f"{where}: corrupt lt3d metadata '{key.decode()}' (a JSON {type(value).__name__}, "
                        f"expected a {expected.__name__})")
    return value


def read_parquet(path: str | Path, kind: TableKind | None = None, *, require_score: bool = False,
                 taxonomy: str | None = None, dictionary_strings: bool = False) -> Table:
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
            strings = [f.name for f in parquet.schema_arrow
                       if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)] if dictionary_strings else []
            if not strings:
                data = parquet.read()
        if strings:
            with pq.ParquetFile(path, read_dictionary=strings) as parquet:
                data = parquet.read()
    except (pa.ArrowException, OSError) as exc:
        raise LT3DError(f"{path}: not a readable Parquet file ({str(exc).splitlines()[0]})") from None
    meta = dict(data.schema.metadata or {})
    file_kind = _decode(meta, META_KIND, path)
    if file_kind is not None:
        try:
            found = TableKind(file_kind)
        except ValueError:
            raise LT3DError(f"{path}: unknown table kind '{file_kind}' in metadata") from None
        if kind is not None and found is not kind:
            raise LT3DError(f"{path}: is a {found.value} table, expected {kind.value}")
        kind = found
    if kind is None:
        kind = infer_kind(data.column_names, str(path))
    taxonomy_name = _decode(meta, META_TAXONOMY, path)
    given = load_taxonomy(taxonomy) if taxonomy is not None else None
    if given is not None and taxonomy_name is not None and taxonomy_name not in (taxonomy, given.name):
        raise LT3DError(f"{path}: its labels are in taxonomy '{taxonomy_name}', not '{given.name}' as --taxonomy says "
                        f"(relabel with: lt3d-fuse convert {path.name} --to-taxonomy {given.name} -o ...)")
    frame = _decode(meta, META_FRAME, path)
    if frame is not None and frame not in {f.value for f in Frame}:
        raise LT3DError(f"{path}: corrupt lt3d metadata 'lt3d.frame' ('{frame}', expected "
                        f"{' or '.join(f.value for f in Frame)})")
    provenance = _decode_json(meta, META_PROVENANCE, path, list, [])
    if not all(isinstance(step, dict) for step in provenance):
        raise LT3DError(f"{path}: corrupt lt3d metadata 'lt3d.provenance' (expected a list of objects)")
    samples = _decode_json(meta, META_SAMPLES, path, list, None)
    if samples is not None and not all(isinstance(t, str) for t in samples):
        raise LT3DError(f"{path}: corrupt lt3d metadata 'lt3d.samples' (expected a list of sample tokens)")
    extra = _decode_json(meta, META_EXTRA, path, dict, {})
    if file_kind is None and kind in (TableKind.BOXES3D, TableKind.BOXES2D) and "label" in data.column_names:
        # A plain Parquet table (pandas, polars, another tool; lt3d's own tables say their kind and,
        # where they have one, their taxonomy): its labels must still be a
        # taxonomy's, or 'Car' vs 'car' would drop boxes silently downstream.
        if given is not None:
            taxonomy_name = str(taxonomy)  # as given: a custom taxonomy's file path loads again downstream
        elif data.num_rows:
            labels = pc.unique(data.column("label")).to_pylist()
            taxonomy_name = infer_taxonomy([x for x in labels if x is not None], str(path))
    try:
        taxonomy = given if given is not None else load_taxonomy(taxonomy_name) if taxonomy_name else None
    except LT3DError as exc:
        raise LT3DError(f"{path}: lt3d metadata 'lt3d.taxonomy': {exc}") from None
    data, problems = validate_arrow(data, kind, str(path), taxonomy, gt=not require_score)
    raise_if_problems(problems, str(path))
    return Table(
        data=data.replace_schema_metadata(None),
        kind=kind,
        frame=Frame(frame) if frame else None,
        taxonomy=taxonomy_name,
        provenance=tuple(provenance),
        samples=tuple(samples) if samples is not None else None,
        extra=extra,
    )


def refuse_overwriting_inputs(output: str | Path, inputs: list[str | Path]) -> None:
    """An output path equal to an input path is refused before any work is done."""
    out = Path(output).resolve()
    for inp in inputs:
        if inp is not None and Path(inp).resolve() == out:
            raise LT3DError(f"output {output} is the same file as input {inp}; refusing to overwrite an input")


def _make_parents(path: Path) -> Path | None:
    """Create ``path``'s missing parent folders; return the topmost one created (removed again if
    the write fails, so that a failed command leaves nothing behind), or None."""
    created = None
    for parent in path.parents:
        if parent.exists():
            break
        created = parent
    path.parent.mkdir(parents=True, exist_ok=True)
    return created


def write_error(path: Path, exc: OSError) -> LT3DError:
    """One line naming the output path and the cause of a filesystem failure (read-only folder,
    full disk, a folder where a file is expected, a file where a folder is needed)."""
    if isinstance(exc, IsADirectoryError) and path.is_dir():
        return LT3DError(f"cannot write {path}: it is an existing folder (give a file path)")
    blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        return LT3DError(f"cannot write {path}: {blocking} is a file, not a folder")
    return LT3DError(f"cannot write {path}: {exc.strerror or exc}")


@contextlib.contextmanager
def _removed_on_failure(path: Path, tmp_suffix: str, make_tmp):
    """The shared core of the atomic writers: create missing parents and a temporary sibling, yield
    it, and on any failure or interruption remove the temporary and the parents created; an
    OSError becomes an LT3DError naming ``path``."""
    try:
        created = _make_parents(path)
    except OSError as exc:
        raise write_error(path, exc) from exc
    tmp = None
    try:
        tmp = make_tmp(prefix=f".{path.name}.", suffix=tmp_suffix, dir=path.parent)
        try:
            yield tmp
        except BaseException:
            if os.path.isdir(tmp):
                shutil.rmtree(tmp, ignore_errors=True)
            elif os.path.exists(tmp):
                os.unlink(tmp)
            raise
    except BaseException as exc:
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        if isinstance(exc, OSError) and _concerns_output(exc, path):
            raise write_error(path, exc) from exc
        if isinstance(exc, LT3DError) and tmp and tmp in str(exc):
            # A file written inside a temporary output folder: name where it was going.
            raise LT3DError(str(exc).replace(tmp, str(path))) from exc
        raise


def _concerns_output(exc: OSError, path: Path) -> bool:
    """Whether a filesystem error came from writing ``path`` (or its temporary), rather than from
    reading some input inside the ``with`` block (that error keeps its own file name)."""
    names = [str(n) for n in (exc.filename, exc.filename2) if n]
    targets = [str(path), *(str(p) for p in path.parents)]
    tmp_prefix = str(path.parent / f".{path.name}.")
    return not names or any(n in targets or n.startswith(tmp_prefix) for n in names)


def _mkstemp_path(**kwargs) -> str:
    fd, tmp = tempfile.mkstemp(**kwargs)
    os.close(fd)
    return tmp


def atomic_write_bytes(path: str | Path, write, *, tmp_suffix: str = ".tmp") -> None:
    """Call ``write(tmp_path)`` then rename onto ``path``: readers never see a partial file, and a
    failure (LT3DError naming ``path`` for filesystem errors) leaves nothing behind. ``tmp_suffix``
    is for writers that insist on an extension (``np.savez``)."""
    path = Path(path)
    with _removed_on_failure(path, tmp_suffix, _mkstemp_path) as tmp:
        write(tmp)
        if path.is_dir():
            raise IsADirectoryError(21, "Is a directory", str(path))
        os.replace(tmp, path)


@contextlib.contextmanager
def atomic_output_dir(path: str | Path):
    """Yield a temporary sibling folder to write a multi-file output into; on success its files
    replace the same names in ``path`` (or it becomes ``path``), on any failure or interruption it
    is removed. Readers never see half a report."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise LT3DError(f"cannot write {path}: it exists and is not a folder")
    with _removed_on_failure(path, ".tmp", tempfile.mkdtemp) as tmp:
        tmp = Path(tmp)
        yield tmp
        if path.exists():
            for entry in tmp.iterdir():
                target = path / entry.name
                if target.is_dir() and not target.is_symlink():
                    shutil.rmtree(target)
                os.replace(entry, target)
            tmp.rmdir()
        else:
            os.replace(tmp, path)


def write_parquet(table: Table, path: str | Path) -> None:
    """Write a table with its metadata, atomically."""
    arrow = table.to_arrow()
    atomic_write_bytes(path, lambda tmp: pq.write_table(arrow, tmp))


def write_text(path: str | Path, text: str) -> None:
    def _write(tmp: str) -> None:
        Path(tmp).write_text(text)

    atomic_write_bytes(path, _write)


def read_boxes3d(path: str | Path, *, taxonomy: str | None = None, dictionary_strings: bool = False) -> Table:
    """A Boxes3D table from Parquet, a nuScenes results JSON, or AV2 feather/CSV (by extension);
    ``dictionary_strings`` as for ``read_parquet`` (Parquet only)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in PARQUET_SUFFIXES:
        return read_parquet(path, TableKind.BOXES3D, taxonomy=taxonomy, dictionary_strings=dictionary_strings)
    if suffix == ".json":
        from lt3d.convert.nuscenes_json import read_nuscenes_results

        return read_nuscenes_results(path, taxonomy=taxonomy)
    if suffix in (".feather", ".arrow", ".csv"):
        from lt3d.convert.av2 import read_av2_boxes

        return read_av2_boxes(path, taxonomy=taxonomy or "av2")
    raise LT3DError(f"{path}: unknown 3D box format '{suffix}' (expected .parquet, .json, .feather or .csv)")


BOXES3D_OUTPUT_SUFFIXES = (*PARQUET_SUFFIXES, ".json", ".feather", ".arrow", ".csv")


def check_boxes3d_output(path: str | Path) -> None:
    """Refuse, before any work, an output path whose extension names no 3D box format."""
    if Path(path).suffix.lower() not in BOXES3D_OUTPUT_SUFFIXES:
        raise LT3DError(f"{path}: a 3D box table is written as .parquet, .json (nuScenes results), .feather or .csv "
                        "(AV2)")


def write_boxes3d(table: Table, path: str | Path) -> None:
    """Write a Boxes3D table in the format its extension names (see ``read_boxes3d``), atomically."""
    check_boxes3d_output(path)
    suffix = Path(path).suffix.lower()
    if suffix in PARQUET_SUFFIXES:
        write_parquet(table, path)
    elif suffix == ".json":
        from lt3d.convert.nuscenes_json import write_nuscenes_results

        write_nuscenes_results(table, path)
    else:
        from lt3d.convert.av2 import write_av2_boxes

        write_av2_boxes(table, path)


def write_detections(table: Table, path: str | Path) -> None:
    """A detector's table by extension: Boxes3D as ``write_boxes3d``; Boxes2D as Parquet or, to
    ``.json``, a COCO dataset (``lt3d.convert.coco``)."""
    suffix = Path(path).suffix.lower()
    if table.kind is TableKind.BOXES3D:
        write_boxes3d(table, path)
    elif table.kind is TableKind.BOXES2D and suffix == ".json":
        from lt3d.convert.coco import write_coco

        write_coco(table, path)
    elif suffix in PARQUET_SUFFIXES:
        write_parquet(table, path)
    else:
        raise LT3DError(f"{path}: a {table.kind.value} table is written as .parquet"
                        + (" or .json (COCO)" if table.kind is TableKind.BOXES2D else ""))

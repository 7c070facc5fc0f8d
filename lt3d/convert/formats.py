"""The one registry of table formats: ``FORMATS`` holds, per format, the extensions it is read
from and written to, the table kinds it holds, and its reader and writer; every lookup (what a
file is, by extension and then its first bytes; how to read or write it; what a kind can be
written as) goes through it. The library (``read_table``, ``write_table``, ``read_boxes3d``) and
the CLI (``--from``/``--to``) both use it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING

from lt3d.errors import LT3DError
from lt3d.files import PARQUET_SUFFIXES

if TYPE_CHECKING:
    from lt3d.tables.schema import TableKind
    from lt3d.tables.table import Table

# pyarrow and the converters are imported where a file is read or written: the CLI imports this
# module at start-up for its --from/--to choices.


class Fmt(str, Enum):
    parquet = "parquet"
    nuscenes_json = "nuscenes-json"
    av2_feather = "av2-feather"
    av2_csv = "av2-csv"
    boxes2d_csv = "boxes2d-csv"
    boxes2d_txt = "boxes2d-txt"
    coco = "coco"
    mmdet3d_pkl = "mmdet3d-pkl"


@dataclass(frozen=True)
class ReadOptions:
    """What ``read_table`` was asked for, as each reader takes it."""

    taxonomy: str | None = None
    kind: TableKind | None = None
    image_map: Path | None = None
    infos: Path | None = None
    dictionary_strings: bool = False
    cameras: Table | None = None


@dataclass(frozen=True)
class FormatSpec:
    """One format: ``suffixes`` it is read from (and written to, where it has a ``write``);
    ``kinds``: the ``TableKind`` values it holds (None: every kind); ``claims``: for a suffix two
    formats share, whether the file is this one (from its first bytes or header); ``folder``: read
    from a folder; ``options``: the ``ReadOptions`` only this format takes, ``what`` naming its
    input for them; ``written_as``: what a table of a kind it holds can be written as.
    """

    suffixes: tuple[str, ...]
    kinds: frozenset[str] | None
    read: Callable[[Path, ReadOptions], Table]
    write: Callable[[Table, Path, str | None], None] | None = None
    claims: Callable[[Path], bool] | None = None
    folder: bool = False
    options: tuple[str, ...] = ()
    what: str = ""
    written_as: str = ""

    def holds(self, kind: TableKind) -> bool:
        return self.kinds is None or kind.value in self.kinds


def _read_parquet(path: Path, opts: ReadOptions) -> Table:
    from lt3d.tables.io import read_parquet

    return read_parquet(path, opts.kind, taxonomy=opts.taxonomy, dictionary_strings=opts.dictionary_strings)


def _write_parquet(table: Table, path: Path, _coco_kind: str | None) -> None:
    from lt3d.tables.io import write_parquet

    write_parquet(table, path)


def _read_nuscenes_json(path: Path, opts: ReadOptions) -> Table:
    from lt3d.convert.nuscenes_json import read_nuscenes_results

    return read_nuscenes_results(path, taxonomy=opts.taxonomy)


def _write_nuscenes_json(table: Table, path: Path, _coco_kind: str | None) -> None:
    from lt3d.convert.nuscenes_json import write_nuscenes_results

    write_nuscenes_results(table, path)


def _read_av2(path: Path, opts: ReadOptions) -> Table:
    from lt3d.convert.av2 import read_av2_boxes

    return read_av2_boxes(path, taxonomy=opts.taxonomy or "av2")


def _write_av2(table: Table, path: Path, _coco_kind: str | None) -> None:
    from lt3d.convert.av2 import write_av2_boxes

    write_av2_boxes(table, path)


def _read_boxes2d_csv(path: Path, opts: ReadOptions) -> Table:
    from lt3d.convert.boxes2d import read_boxes2d_csv

    return read_boxes2d_csv(path, taxonomy=opts.taxonomy or "nuscenes-lt3d")


def _is_boxes2d_csv(path: Path) -> bool:
    header = path.open().readline() if path.is_file() else ""
    return "x1" in header.split(",")


def _read_boxes2d_txt(path: Path, opts: ReadOptions) -> Table:
    from lt3d.convert.boxes2d import read_boxes2d_txt_dir

    return read_boxes2d_txt_dir(path, taxonomy=opts.taxonomy or "nuscenes-lt3d")


def _read_coco(path: Path, opts: ReadOptions) -> Table:
    from lt3d.convert.coco import read_coco_detections

    return read_coco_detections(
        path, taxonomy=opts.taxonomy or "nuscenes-lt3d", image_map=opts.image_map, cameras=opts.cameras
    )


def _write_coco(table: Table, path: Path, coco_kind: str | None) -> None:
    from lt3d.convert.coco import write_coco

    write_coco(table, path, coco_kind)


def _read_mmdet3d(path: Path, opts: ReadOptions) -> Table:
    if opts.infos is None:
        raise LT3DError(
            f"{path}: an mmdet3d results.pkl needs `infos` (the infos the model was run on: sample tokens and poses)"
        )
    from lt3d.convert.mmdet3d_results import read_mmdet3d_results

    return read_mmdet3d_results(path, opts.infos)


BOXES3D, BOXES2D = frozenset({"boxes3d"}), frozenset({"boxes2d"})
# In lookup order: of the formats sharing an extension, one that claims the file comes first,
# then the first listed (nuScenes JSON before COCO, AV2 CSV before 2D CSV).
FORMATS: dict[Fmt, FormatSpec] = {
    Fmt.parquet: FormatSpec(PARQUET_SUFFIXES, None, _read_parquet, _write_parquet, written_as="parquet"),
    Fmt.nuscenes_json: FormatSpec((".json",), BOXES3D, _read_nuscenes_json, _write_nuscenes_json),
    Fmt.av2_feather: FormatSpec((".feather", ".arrow"), BOXES3D, _read_av2, _write_av2),
    Fmt.av2_csv: FormatSpec((".csv",), BOXES3D, _read_av2, _write_av2),
    Fmt.boxes2d_csv: FormatSpec((".csv",), BOXES2D, _read_boxes2d_csv, claims=_is_boxes2d_csv),
    Fmt.boxes2d_txt: FormatSpec((), BOXES2D, _read_boxes2d_txt, folder=True),
    Fmt.coco: FormatSpec(
        (".json",),
        BOXES2D,
        _read_coco,
        _write_coco,
        claims=lambda path: json_flavour(path) is Fmt.coco,
        options=("image_map",),
        what="COCO input",
        written_as="COCO JSON",
    ),
    Fmt.mmdet3d_pkl: FormatSpec((".pkl",), BOXES3D, _read_mmdet3d, options=("infos",), what="an mmdet3d results.pkl"),
}


def _by_suffix(
    suffix: str, path: Path | None = None, kind: TableKind | None = None, writing: bool = False
) -> list[Fmt]:
    """The formats of ``suffix`` (holding ``kind``, with a writer when ``writing``), the one that
    claims ``path`` first.
    """
    found = [
        fmt
        for fmt, spec in FORMATS.items()
        if suffix in spec.suffixes and (kind is None or spec.holds(kind)) and (spec.write is not None or not writing)
    ]
    if path is None:
        return found
    claimed = [fmt for fmt in found if (claims := FORMATS[fmt].claims) is not None and claims(path)]
    return claimed + [fmt for fmt in found if FORMATS[fmt].claims is None]


def sniff_format(path: Path) -> Fmt | None:
    """The format the file's first bytes show (Parquet, Arrow/Feather, JSON), or None (CSV, text,
    unreadable): lets a wrong --from be named as the cause instead of blaming the file.
    """
    try:
        with path.open("rb") as fh:
            head = fh.read(8)
    except OSError:
        return None
    if head.startswith(b"PAR1"):
        return Fmt.parquet
    if head.startswith((b"ARROW1", b"FEA1")):
        return Fmt.av2_feather
    if head.lstrip()[:1] == b"{":
        return Fmt.nuscenes_json
    return None


def check_given_format(path: Path, given: Fmt) -> None:
    found = sniff_format(path) if path.is_file() else None
    if found is Fmt.nuscenes_json and given is Fmt.coco:
        return  # both JSON; the COCO reader names what is wrong inside
    if found is not None and found is not given:
        raise LT3DError(
            f"{path}: `fmt='{given.value}'` was given, but the file is {found.value} "
            f"(pass `fmt='{found.value}'`, or leave `fmt` out)"
        )


def input_format(path: Path) -> Fmt:
    """The format of the file (or folder) at ``path``: by extension, then its first bytes."""
    if path.is_dir():
        return next(fmt for fmt, spec in FORMATS.items() if spec.folder)
    found = _by_suffix(path.suffix.lower(), path)
    if not found:
        raise LT3DError(
            f"{path}: cannot tell the format from the extension (.parquet, .json, .feather, .arrow or .csv); pass `fmt`"
        )
    return found[0]


def json_flavour(path: Path) -> Fmt:
    """NuScenes results (an object with 'results') or COCO detections (a list, or an object with
    'annotations'/'images'), from the file's start.
    """
    try:
        with path.open("rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        return Fmt.nuscenes_json  # its reader names the problem
    start = head.lstrip()[:1]
    if start == b"[" or (b'"results"' not in head and (b'"annotations"' in head or b'"images"' in head)):
        return Fmt.coco
    return Fmt.nuscenes_json


def output_format(path: Path, kind: TableKind | None = None) -> Fmt:
    """The format to write ``path`` in, by its extension: the first that holds ``kind`` (a
    ``.json`` of 2D boxes is COCO), else the first with a writer.
    """
    suffix = path.suffix.lower()
    found = (_by_suffix(suffix, kind=kind, writing=True) if kind is not None else []) or _by_suffix(
        suffix, writing=True
    )
    if not found:
        raise LT3DError(f"{path}: cannot tell the output format from the extension; pass `to_fmt`")
    return found[0]


def read_table(
    path: str | Path,
    fmt: Fmt | str | None = None,
    *,
    taxonomy: str | None = None,
    kind: TableKind | str | None = None,
    image_map: Path | None = None,
    infos: Path | None = None,
    dictionary_strings: bool = False,
    cameras: Table | None = None,
) -> Table:
    """Any table lt3d reads: lt3d Parquet, a nuScenes results JSON, AV2 feather/CSV, COCO
    detections, 2D CSV or a folder of ``<token>@<CAM>.txt`` files, an mmdet3d ``results.pkl``.

    Args:
        path: the file (or folder of 2D text files).
        fmt: its format (a ``Fmt`` or its value); default from the extension and, for JSON and
            CSV, the file's start.
        taxonomy: the labels' taxonomy for inputs that do not declare one (Parquet tables that
            declare another are refused).
        kind: expected kind (Parquet: a plain table's kind; other formats: checked).
        image_map: COCO input: image id -> sample token and camera.
        cameras: COCO input: a cameras table whose ``image_path`` resolves images named by their
            file (``samples/CAM_*/...jpg``) to a sample and camera.
        infos: mmdet3d results.pkl input: the infos it was computed on.
        dictionary_strings: Parquet only, as for ``read_parquet``.
    """
    from lt3d.tables.schema import TableKind

    path = Path(path)
    guessed = fmt is None
    fmt = input_format(path) if fmt is None else Fmt(fmt)
    spec = FORMATS[fmt]
    kind = TableKind(kind) if kind is not None else None
    for option, value in (("image_map", image_map), ("infos", infos)):
        if value is not None and option not in spec.options:
            owner = next(s for s in FORMATS.values() if option in s.options)
            raise LT3DError(f"`{option}` applies to {owner.what}; {path} is read as {fmt.value}")
    if kind is not None and spec.kinds is not None and not spec.holds(kind):
        raise LT3DError(f"{path}: `kind='{kind.value}'` does not fit a {fmt.value} input")
    opts = ReadOptions(taxonomy, kind, image_map, infos, dictionary_strings, cameras)
    try:
        return spec.read(path, opts)
    except LT3DError as exc:
        if fmt is not Fmt.coco or not guessed:
            raise
        # The format was guessed from the file's start: say so, or a list of something else
        # fails with a COCO complaint that names no cause.
        raise LT3DError(
            f"{exc} (read as COCO detections: the JSON is a list or has 'annotations'/'images'; a "
            "nuScenes results file is an object with 'results')"
        ) from None


def write_table(
    table: Table, path: str | Path, to_fmt: Fmt | str | None = None, *, coco_kind: str | None = None
) -> Fmt:
    """Write ``table`` atomically in ``to_fmt`` (default from the extension; a ``.json`` of 2D boxes
    is COCO); returns the format written. A kind the format cannot hold is refused first.
    """
    path = Path(path)
    out_fmt = output_format(path, table.kind) if to_fmt is None else Fmt(to_fmt)
    spec = FORMATS[out_fmt]
    if spec.write is None:
        raise LT3DError(f"{out_fmt.value} is an input-only format")
    if not spec.holds(table.kind):
        if out_fmt is Fmt.coco:
            raise LT3DError(f"COCO output holds 2D detections; this is a {table.kind.value} table")
        writers = [s.written_as or f.value for f, s in FORMATS.items() if s.write is not None and s.holds(table.kind)]
        raise LT3DError(f"a {table.kind.value} table can only be written as {' or '.join(writers)}")
    spec.write(table, path, coco_kind)
    return out_fmt


def read_rgb_boxes3d(path: str | Path, *, taxonomy: str | None = None, dictionary_strings: bool = False) -> Table:
    """``read_boxes3d`` for the filter's RGB evidence: a file of 2D boxes given there is named as
    what it is, with where 2D boxes go, instead of failing as a malformed 3D file.
    """
    try:
        return read_boxes3d(path, taxonomy=taxonomy, dictionary_strings=dictionary_strings)
    except LT3DError as exc:
        what = two_d_kind(Path(path))
        if what is None:
            raise
        raise LT3DError(
            f"{path}: holds 2D boxes ({what}); the filter takes RGB 3D detections (a Boxes3D table or a "
            "nuScenes results JSON, such as FCOS3D's); 2D boxes feed rescore or latefuse (their "
            "`boxes2d` evidence)"
        ) from exc


def two_d_kind(path: Path) -> str | None:
    """What kind of 2D box file ``path`` is (COCO, a 2D CSV or text folder, a Boxes2D Parquet), or
    None when it is none of them.
    """
    try:
        fmt = input_format(path)
    except LT3DError:
        return None
    if fmt in (Fmt.coco, Fmt.boxes2d_csv, Fmt.boxes2d_txt):
        return {Fmt.coco: "COCO detections", Fmt.boxes2d_csv: "a 2D box CSV", Fmt.boxes2d_txt: "2D text files"}[fmt]
    if fmt is Fmt.parquet:
        import pyarrow.parquet as pq

        try:
            meta = pq.read_schema(path).metadata or {}
        except Exception:  # noqa: BLE001 (an unreadable file is read_boxes3d's error to name)
            return None
        if meta.get(b"lt3d.kind") == b"boxes2d" or {"x1", "y1", "x2", "y2"} <= set(pq.read_schema(path).names):
            return "a Boxes2D table"
    return None


def read_boxes3d(path: str | Path, *, taxonomy: str | None = None, dictionary_strings: bool = False) -> Table:
    """A Boxes3D table from Parquet, a nuScenes results JSON, or AV2 feather/CSV (by extension);
    ``dictionary_strings`` as for ``read_parquet`` (Parquet only).
    """
    from lt3d.tables.schema import TableKind

    path = Path(path)
    suffix = path.suffix.lower()
    found = [fmt for fmt in _by_suffix(suffix, kind=TableKind.BOXES3D) if fmt is not Fmt.mmdet3d_pkl]
    if not found:
        raise LT3DError(f"{path}: unknown 3D box format '{suffix}' (expected .parquet, .json, .feather or .csv)")
    opts = ReadOptions(taxonomy, TableKind.BOXES3D, dictionary_strings=dictionary_strings)
    return FORMATS[found[0]].read(path, opts)


# The extensions a Boxes3D table can be written to (a .pkl is read with its infos, never written).
_BOXES3D_WRITERS = [spec for spec in FORMATS.values() if spec.write is not None and (spec.kinds or BOXES3D) >= BOXES3D]
BOXES3D_OUTPUT_SUFFIXES = tuple(dict.fromkeys(suffix for spec in _BOXES3D_WRITERS for suffix in spec.suffixes))


def check_boxes3d_output(path: str | Path) -> None:
    """Refuse, before any work, an output path whose extension names no 3D box format."""
    if Path(path).suffix.lower() not in BOXES3D_OUTPUT_SUFFIXES:
        raise LT3DError(
            f"{path}: a 3D box table is written as .parquet, .json (nuScenes results), .feather or .csv (AV2)"
        )


def write_boxes3d(table: Table, path: str | Path) -> None:
    """Write a Boxes3D table in the format its extension names (see ``read_boxes3d``), atomically."""
    from lt3d.tables.schema import TableKind

    check_boxes3d_output(path)
    FORMATS[output_format(Path(path), TableKind.BOXES3D)].write(table, Path(path), None)  # type: ignore[misc]


def check_detections_output(path: str | Path, kind: TableKind) -> None:
    """Refuse, before any work, an output path ``write_detections`` cannot write a ``kind``
    (a ``TableKind``) table to: Boxes3D as ``check_boxes3d_output``; Boxes2D as Parquet or COCO
    ``.json``.
    """
    from lt3d.tables.schema import TableKind

    if kind is TableKind.BOXES3D:
        check_boxes3d_output(path)
    elif not _by_suffix(Path(path).suffix.lower(), kind=kind, writing=True):
        raise LT3DError(f"{path}: a {kind.value} table is written as .parquet or .json (a COCO detections file)")


def write_detections(table: Table, path: str | Path) -> None:
    """A detector's table by extension: Boxes3D as ``write_boxes3d``; Boxes2D as Parquet or, to
    ``.json``, a COCO dataset (``lt3d.convert.coco``: one self-contained file per detection run).
    """
    from lt3d.tables.schema import TableKind

    if table.kind is TableKind.BOXES3D:
        write_boxes3d(table, path)
        return
    found = _by_suffix(Path(path).suffix.lower(), kind=table.kind, writing=True)
    if not found:
        raise LT3DError(
            f"{path}: a {table.kind.value} table is written as .parquet"
            + (" or .json (COCO)" if table.kind is TableKind.BOXES2D else "")
        )
    FORMATS[found[0]].write(table, Path(path), "dataset")  # type: ignore[misc]

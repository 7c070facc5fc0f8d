"""The one registry of table formats: what a file is (extension, then its first bytes), and the
reader or writer for it. The library (``read_table``, ``write_table``, ``read_boxes3d``) and the CLI
(``--from``/``--to``) both use it.
"""

from __future__ import annotations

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
    if path.is_dir():
        return Fmt.boxes2d_txt
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        return Fmt.parquet
    if suffix == ".json":
        return json_flavour(path)
    if suffix == ".pkl":
        return Fmt.mmdet3d_pkl
    if suffix in (".feather", ".arrow"):
        return Fmt.av2_feather
    if suffix == ".csv":
        header = path.open().readline() if path.is_file() else ""
        return Fmt.boxes2d_csv if "x1" in header.split(",") else Fmt.av2_csv
    raise LT3DError(
        f"{path}: cannot tell the format from the extension (.parquet, .json, .feather, .arrow or .csv); pass `fmt`"
    )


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


def output_format(path: Path) -> Fmt:
    suffix = path.suffix.lower()
    mapping = {
        ".parquet": Fmt.parquet,
        ".pq": Fmt.parquet,
        ".json": Fmt.nuscenes_json,
        ".feather": Fmt.av2_feather,
        ".arrow": Fmt.av2_feather,
        ".csv": Fmt.av2_csv,
    }
    if suffix not in mapping:
        raise LT3DError(f"{path}: cannot tell the output format from the extension; pass `to_fmt`")
    return mapping[suffix]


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
    from lt3d.tables.io import read_parquet
    from lt3d.tables.schema import TableKind

    path = Path(path)
    guessed = fmt is None
    fmt = input_format(path) if fmt is None else Fmt(fmt)
    kind = TableKind(kind) if kind is not None else None
    if image_map is not None and fmt is not Fmt.coco:
        raise LT3DError(f"`image_map` applies to COCO input; {path} is read as {fmt.value}")
    if infos is not None and fmt is not Fmt.mmdet3d_pkl:
        raise LT3DError(f"`infos` applies to an mmdet3d results.pkl; {path} is read as {fmt.value}")
    from lt3d.convert.av2 import read_av2_boxes
    from lt3d.convert.boxes2d import read_boxes2d_csv, read_boxes2d_txt_dir
    from lt3d.convert.nuscenes_json import read_nuscenes_results

    if fmt is Fmt.parquet:
        return read_parquet(path, kind, taxonomy=taxonomy, dictionary_strings=dictionary_strings)
    if kind is not None and kind is not (
        TableKind.BOXES2D if fmt in (Fmt.boxes2d_csv, Fmt.boxes2d_txt, Fmt.coco) else TableKind.BOXES3D
    ):
        raise LT3DError(f"{path}: `kind='{kind.value}'` does not fit a {fmt.value} input")
    if fmt is Fmt.nuscenes_json:
        return read_nuscenes_results(path, taxonomy=taxonomy)
    if fmt in (Fmt.av2_feather, Fmt.av2_csv):
        return read_av2_boxes(path, taxonomy=taxonomy or "av2")
    if fmt is Fmt.boxes2d_csv:
        return read_boxes2d_csv(path, taxonomy=taxonomy or "nuscenes-lt3d")
    if fmt is Fmt.boxes2d_txt:
        return read_boxes2d_txt_dir(path, taxonomy=taxonomy or "nuscenes-lt3d")
    if fmt is Fmt.mmdet3d_pkl:
        if infos is None:
            raise LT3DError(
                f"{path}: an mmdet3d results.pkl needs `infos` (the infos the model was run on: sample "
                "tokens and poses)"
            )
        from lt3d.convert.mmdet3d_results import read_mmdet3d_results

        return read_mmdet3d_results(path, infos)
    if fmt is Fmt.coco:
        from lt3d.convert.coco import read_coco_detections

        try:
            return read_coco_detections(
                path, taxonomy=taxonomy or "nuscenes-lt3d", image_map=image_map, cameras=cameras
            )
        except LT3DError as exc:
            if not guessed:
                raise
            # The format was guessed from the file's start: say so, or a list of something else
            # fails with a COCO complaint that names no cause.
            raise LT3DError(
                f"{exc} (read as COCO detections: the JSON is a list or has 'annotations'/'images'; a "
                "nuScenes results file is an object with 'results')"
            ) from None
    raise NotImplementedError(fmt)


def write_table(
    table: Table, path: str | Path, to_fmt: Fmt | str | None = None, *, coco_kind: str | None = None
) -> Fmt:
    """Write ``table`` atomically in ``to_fmt`` (default from the extension; a ``.json`` of 2D boxes
    is COCO); returns the format written. A kind the format cannot hold is refused first.
    """
    from lt3d.convert.av2 import write_av2_boxes
    from lt3d.convert.coco import write_coco
    from lt3d.convert.nuscenes_json import write_nuscenes_results
    from lt3d.tables.io import write_parquet
    from lt3d.tables.schema import TableKind

    path = Path(path)
    out_fmt = output_format(path) if to_fmt is None else Fmt(to_fmt)
    if table.kind is TableKind.BOXES2D and out_fmt is Fmt.nuscenes_json and to_fmt is None:
        out_fmt = Fmt.coco  # a .json of 2D detections: COCO (nuScenes results hold 3D boxes)
    if out_fmt is Fmt.coco and table.kind is not TableKind.BOXES2D:
        raise LT3DError(f"COCO output holds 2D detections; this is a {table.kind.value} table")
    if (
        table.kind not in (TableKind.BOXES3D, TableKind.BOXES2D)
        and out_fmt is not Fmt.parquet
        or table.kind is TableKind.BOXES2D
        and out_fmt not in (Fmt.parquet, Fmt.coco)
    ):
        raise LT3DError(
            f"a {table.kind.value} table can only be written as parquet"
            + (" or COCO JSON" if table.kind is TableKind.BOXES2D else "")
        )
    if out_fmt is Fmt.parquet:
        write_parquet(table, path)
    elif out_fmt is Fmt.coco:
        write_coco(table, path, coco_kind)
    elif out_fmt is Fmt.nuscenes_json:
        write_nuscenes_results(table, path)
    elif out_fmt in (Fmt.av2_feather, Fmt.av2_csv):
        write_av2_boxes(table, path)
    else:
        raise LT3DError(f"{out_fmt.value} is an input-only format")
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
    from lt3d.tables.io import read_parquet
    from lt3d.tables.schema import TableKind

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
        raise LT3DError(
            f"{path}: a 3D box table is written as .parquet, .json (nuScenes results), .feather or .csv (AV2)"
        )


def write_boxes3d(table: Table, path: str | Path) -> None:
    """Write a Boxes3D table in the format its extension names (see ``read_boxes3d``), atomically."""
    from lt3d.tables.io import write_parquet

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


def check_detections_output(path: str | Path, kind) -> None:
    """Refuse, before any work, an output path ``write_detections`` cannot write a ``kind``
    (a ``TableKind``) table to: Boxes3D as ``check_boxes3d_output``; Boxes2D as Parquet or COCO
    ``.json``.
    """
    from lt3d.tables.schema import TableKind

    if kind is TableKind.BOXES3D:
        check_boxes3d_output(path)
    elif Path(path).suffix.lower() not in (*PARQUET_SUFFIXES, ".json"):
        raise LT3DError(f"{path}: a {kind.value} table is written as .parquet or .json (a COCO detections file)")


def write_detections(table: Table, path: str | Path) -> None:
    """A detector's table by extension: Boxes3D as ``write_boxes3d``; Boxes2D as Parquet or, to
    ``.json``, a COCO dataset (``lt3d.convert.coco``).
    """
    from lt3d.tables.io import write_parquet
    from lt3d.tables.schema import TableKind

    suffix = Path(path).suffix.lower()
    if table.kind is TableKind.BOXES3D:
        write_boxes3d(table, path)
    elif table.kind is TableKind.BOXES2D and suffix == ".json":
        from lt3d.convert.coco import write_coco

        write_coco(table, path, "dataset")  # one self-contained file per detection run
    elif suffix in PARQUET_SUFFIXES:
        write_parquet(table, path)
    else:
        raise LT3DError(
            f"{path}: a {table.kind.value} table is written as .parquet"
            + (" or .json (COCO)" if table.kind is TableKind.BOXES2D else "")
        )

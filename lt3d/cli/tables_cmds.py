"""``convert``, ``info`` and ``validate``: the detection-table commands."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from lt3d.cli import app
from lt3d.errors import LT3DError


class Fmt(str, Enum):
    parquet = "parquet"
    nuscenes_json = "nuscenes-json"
    av2_feather = "av2-feather"
    av2_csv = "av2-csv"
    boxes2d_csv = "boxes2d-csv"
    boxes2d_txt = "boxes2d-txt"
    coco = "coco"
    mmdet3d_pkl = "mmdet3d-pkl"


def _sniff_format(path: Path) -> Fmt | None:
    """The format the file's first bytes show (Parquet, Arrow/Feather, JSON), or None (CSV, text,
    unreadable): lets a wrong --from be named as the cause instead of blaming the file."""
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


def _check_from(path: Path, given: Fmt) -> None:
    found = _sniff_format(path) if path.is_file() else None
    if found is Fmt.nuscenes_json and given is Fmt.coco:
        return  # both JSON; the COCO reader names what is wrong inside
    if found is not None and found is not given:
        raise LT3DError(f"{path}: --from {given.value} was given, but the file is {found.value} "
                        f"(pass --from {found.value}, or leave --from out)")


def _infer_input_format(path: Path, hint: str = "; pass --from") -> Fmt:
    if path.is_dir():
        return Fmt.boxes2d_txt
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        return Fmt.parquet
    if suffix == ".json":
        return _json_flavour(path)
    if suffix == ".pkl":
        return Fmt.mmdet3d_pkl
    if suffix in (".feather", ".arrow"):
        return Fmt.av2_feather
    if suffix == ".csv":
        header = path.open().readline() if path.is_file() else ""
        return Fmt.boxes2d_csv if "x1" in header.split(",") else Fmt.av2_csv
    raise LT3DError(f"{path}: cannot tell the format from the extension (.parquet, .json, .feather, .arrow or "
                    f".csv){hint}")


def _json_flavour(path: Path) -> Fmt:
    """nuScenes results (an object with 'results') or COCO detections (a list, or an object with
    'annotations'/'images'), from the file's start."""
    try:
        with path.open("rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        return Fmt.nuscenes_json  # its reader names the problem
    start = head.lstrip()[:1]
    if start == b"[" or (b'"results"' not in head and (b'"annotations"' in head or b'"images"' in head)):
        return Fmt.coco
    return Fmt.nuscenes_json


def _infer_output_format(path: Path) -> Fmt:
    suffix = path.suffix.lower()
    mapping = {".parquet": Fmt.parquet, ".pq": Fmt.parquet, ".json": Fmt.nuscenes_json,
               ".feather": Fmt.av2_feather, ".arrow": Fmt.av2_feather, ".csv": Fmt.av2_csv}
    if suffix not in mapping:
        raise LT3DError(f"{path}: cannot tell the output format from the extension; pass --to")
    return mapping[suffix]


class Kind(str, Enum):
    boxes3d = "boxes3d"
    boxes2d = "boxes2d"
    frames = "frames"
    cameras = "cameras"


TAXONOMY_HELP = ("Taxonomy of the labels (name or JSON file) of JSON/CSV inputs and plain Parquet; a table declaring "
                 "another is refused.")
KIND_HELP = "Kind of a plain Parquet table (default: from its columns; lt3d tables say their own)."


def read_any_table(path: Path, fmt: Fmt, taxonomy: str | None, kind: Kind | None = None,
                   image_map: Path | None = None, infos: Path | None = None, dictionary_strings: bool = False):
    from lt3d.convert.av2 import read_av2_boxes
    from lt3d.convert.boxes2d import read_boxes2d_csv, read_boxes2d_txt_dir
    from lt3d.convert.nuscenes_json import read_nuscenes_results
    from lt3d.tables.io import read_parquet

    if fmt is Fmt.parquet:
        from lt3d.tables import TableKind

        return read_parquet(path, TableKind(kind.value) if kind else None, taxonomy=taxonomy,
                            dictionary_strings=dictionary_strings)
    if kind is not None and kind is not (Kind.boxes2d if fmt in (Fmt.boxes2d_csv, Fmt.boxes2d_txt, Fmt.coco)
                                         else Kind.boxes3d):
        raise LT3DError(f"{path}: --kind {kind.value} does not fit a {fmt.value} input")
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
            raise LT3DError(f"{path}: an mmdet3d results.pkl needs --infos (the infos the model was run on: sample "
                            "tokens and poses)")
        from lt3d.convert.mmdet3d_results import read_mmdet3d_results

        return read_mmdet3d_results(path, infos)
    if fmt is Fmt.coco:
        from lt3d.convert.coco import read_coco_detections

        return read_coco_detections(path, taxonomy=taxonomy or "nuscenes-lt3d", image_map=image_map)
    raise NotImplementedError(fmt)


@app.command()
def convert(
    input: Annotated[Path, typer.Argument(help="Input file (or folder of <token>@<CAM>.txt 2D files).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output file; format from its extension.")],
    *,
    taxonomy: Annotated[Optional[str], typer.Option(help="Taxonomy of the labels (name or JSON file).")] = None,
    from_: Annotated[Optional[Fmt], typer.Option("--from", help="Input format (default: from the extension).")] = None,
    to: Annotated[Optional[Fmt], typer.Option(help="Output format (default: from the extension).")] = None,
    to_taxonomy: Annotated[Optional[str], typer.Option(help="Relabel into this taxonomy (classes without a counterpart are dropped).")] = None,
    kind: Annotated[Optional[Kind], typer.Option(help=KIND_HELP)] = None,
    image_map: Annotated[Optional[Path], typer.Option(
        help="COCO input: image id -> sample token and camera (a JSON map, or a COCO dataset with 'images').")] = None,
    infos: Annotated[Optional[Path], typer.Option(
        help="mmdet3d results.pkl input: the infos (.pkl or JSON) it was computed on.")] = None,
) -> None:
    """Convert between nuScenes results JSON, AV2 feather/CSV, COCO and other 2D detection files, and lt3d Parquet."""
    from lt3d.convert.av2 import write_av2_boxes
    from lt3d.convert.nuscenes_json import write_nuscenes_results
    from lt3d.tables import TableKind, refuse_overwriting_inputs, write_parquet

    refuse_overwriting_inputs(output, [input])
    if from_ is not None:
        _check_from(input, from_)
    in_fmt = from_ or _infer_input_format(input)
    out_fmt = to or _infer_output_format(output)
    if image_map is not None and in_fmt is not Fmt.coco:
        raise LT3DError(f"--image-map applies to COCO input; {input} is read as {in_fmt.value}")
    if infos is not None and in_fmt is not Fmt.mmdet3d_pkl:
        raise LT3DError(f"--infos applies to an mmdet3d results.pkl; {input} is read as {in_fmt.value}")
    table = read_any_table(input, in_fmt, taxonomy, kind, image_map, infos)
    if to_taxonomy is not None:
        from lt3d.convert.relabel import relabel
        from lt3d.taxonomy import load_taxonomy

        table, dropped = relabel(table, load_taxonomy(to_taxonomy))
        typer.echo(f"relabelled into {to_taxonomy}: {dropped} row(s) of classes without a counterpart dropped")
    if table.kind is TableKind.BOXES2D and out_fmt is Fmt.nuscenes_json and to is None:
        out_fmt = Fmt.coco  # a .json of 2D detections: COCO (nuScenes results hold 3D boxes)
    if out_fmt is Fmt.coco and table.kind is not TableKind.BOXES2D:
        raise LT3DError(f"COCO output holds 2D detections; {input} is a {table.kind.value} table")
    if table.kind not in (TableKind.BOXES3D, TableKind.BOXES2D) and out_fmt is not Fmt.parquet \
            or table.kind is TableKind.BOXES2D and out_fmt not in (Fmt.parquet, Fmt.coco):
        raise LT3DError(f"a {table.kind.value} table can only be written as parquet"
                        + (" or COCO JSON" if table.kind is TableKind.BOXES2D else ""))
    if out_fmt is Fmt.parquet:
        write_parquet(table, output)
    elif out_fmt is Fmt.coco:
        from lt3d.convert.coco import write_coco

        write_coco(table, output)
    elif out_fmt is Fmt.nuscenes_json:
        write_nuscenes_results(table, output)
    elif out_fmt in (Fmt.av2_feather, Fmt.av2_csv):
        write_av2_boxes(table, output)
    else:
        raise LT3DError(f"{out_fmt.value} is an input-only format")
    typer.echo(f"wrote {output}: {len(table)} {table.kind.value} rows, {len(table.sample_list())} samples")


@app.command()
def info(
    table_path: Annotated[Path, typer.Argument(metavar="TABLE", help="A table (Parquet, nuScenes JSON, AV2 feather).")],
    *,
    json_out: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")] = False,
    kind: Annotated[Optional[Kind], typer.Option(help=KIND_HELP)] = None,
    taxonomy: Annotated[Optional[str], typer.Option(help=TAXONOMY_HELP)] = None,
) -> None:
    """Kind, frame, taxonomy, rows, samples, boxes per class, score quantiles and provenance."""
    import numpy as np

    table = read_any_table(table_path, _infer_input_format(table_path, ""), taxonomy, kind)
    summary: dict = {
        "path": str(table_path),
        "kind": table.kind.value,
        "frame": table.frame.value if table.frame else None,
        "taxonomy": table.taxonomy,
        "rows": len(table),
        "samples": len(table.sample_list()),
    }
    if table.has("label"):
        labels, counts = np.unique(table.col("label").astype(str), return_counts=True)
        order = np.argsort(-counts, kind="stable")
        summary["boxes_per_class"] = {str(labels[i]): int(counts[i]) for i in order}
    if table.has("score") and len(table):
        qs = (0.0, 0.25, 0.5, 0.75, 1.0)
        values = np.quantile(table.col("score").astype(np.float64), qs)
        summary["score_quantiles"] = {f"q{int(q * 100)}": round(float(v), 6) for q, v in zip(qs, values)}
    summary["provenance"] = list(table.provenance)
    if json_out:
        typer.echo(json.dumps(summary, indent=1))
        return
    for key in ("path", "kind", "frame", "taxonomy", "rows", "samples"):
        typer.echo(f"{key:9s} {summary[key]}")
    if "boxes_per_class" in summary:
        typer.echo("boxes per class:")
        for label, n in summary["boxes_per_class"].items():
            typer.echo(f"  {label:28s} {n}")
    if "score_quantiles" in summary:
        typer.echo("score quantiles: " + "  ".join(f"{k}={v:.4f}" for k, v in summary["score_quantiles"].items()))
    typer.echo("provenance:")
    for entry in table.provenance:
        typer.echo(f"  {json.dumps(entry)}")


@app.command()
def validate(
    tables: Annotated[list[Path], typer.Argument(metavar="TABLE...", help="Tables to check.")],
    *,
    kind: Annotated[Optional[Kind], typer.Option(help=KIND_HELP)] = None,
    taxonomy: Annotated[Optional[str], typer.Option(help=TAXONOMY_HELP)] = None,
) -> None:
    """Check tables against the schema; print every problem, exit 1 if any."""
    failures: list[str] = []
    for path in tables:
        try:
            table = read_any_table(path, _infer_input_format(path, ""), taxonomy, kind)
        except LT3DError as exc:
            failures.extend(exc.problems)
            continue
        typer.echo(f"ok: {path} ({table.kind.value}, {len(table)} rows)")
    if failures:
        raise LT3DError(f"{len(failures)} problem(s) found", failures)

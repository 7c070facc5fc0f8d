"""``convert``, ``info`` and ``validate``: the detection-table commands."""

import json
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer

from lt3d.cli.app import app
from lt3d.cli.shared_options import OverwriteOpt
from lt3d.convert.formats import Fmt, check_given_format, read_table
from lt3d.errors import LT3DError


class Kind(str, Enum):
    boxes3d = "boxes3d"
    boxes2d = "boxes2d"
    frames = "frames"
    cameras = "cameras"


TAXONOMY_HELP = (
    "Taxonomy of the labels (name or JSON file) of JSON/CSV inputs and plain Parquet; a table declaring "
    "another is refused."
)
KIND_HELP = "Kind of a plain Parquet table (default: from its columns; lt3d tables say their own)."


@app.command()
def convert(
    input: Annotated[Path, typer.Argument(help="Input file (or folder of <token>@<CAM>.txt 2D files).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output file; format from its extension.")],
    *,
    taxonomy: Annotated[str | None, typer.Option(help="Taxonomy of the labels (name or JSON file).")] = None,
    fmt: Annotated[Fmt | None, typer.Option("--from", help="Input format (default: from the extension).")] = None,
    to_fmt: Annotated[Fmt | None, typer.Option("--to", help="Output format (default: from the extension).")] = None,
    to_taxonomy: Annotated[
        str | None, typer.Option(help="Relabel into this taxonomy (classes without a counterpart are dropped).")
    ] = None,
    kind: Annotated[Kind | None, typer.Option(help=KIND_HELP)] = None,
    image_map: Annotated[
        Path | None,
        typer.Option(
            help="COCO input: image id -> sample token and camera (a JSON map, or a COCO dataset with 'images')."
        ),
    ] = None,
    infos: Annotated[
        Path | None, typer.Option(help="mmdet3d results.pkl input: the infos (.pkl or JSON) it was computed on.")
    ] = None,
    coco_kind: Annotated[
        str | None,
        typer.Option(
            help="COCO output: results (a results list, and its images in <name>.images.json; the default for a scored "
            "table) or dataset (one COCO dataset with scored annotations)."
        ),
    ] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Convert between nuScenes results JSON, AV2 feather/CSV, COCO and other 2D detection files, and lt3d Parquet."""
    from lt3d.convert.formats import write_table
    from lt3d.files import check_file_output

    check_file_output(output, [input, image_map, infos], overwrite)
    if coco_kind is not None and coco_kind not in ("results", "dataset"):
        raise LT3DError(f"--coco-kind must be results or dataset, got {coco_kind!r}")
    if fmt is not None:
        check_given_format(input, fmt)
    table = read_table(
        input, fmt, taxonomy=taxonomy, kind=kind.value if kind else None, image_map=image_map, infos=infos
    )
    if to_taxonomy is not None:
        from lt3d.convert.relabel import relabel
        from lt3d.taxonomy import load_taxonomy

        table, dropped = relabel(table, load_taxonomy(to_taxonomy))
        typer.echo(f"relabelled into {to_taxonomy}: {dropped} row(s) of classes without a counterpart dropped")
    from lt3d.tables.schema import TableKind

    if (
        table.kind is TableKind.BOXES2D
        and output.suffix.lower() == ".json"
        and (coco_kind or ("results" if table.has("score") else "dataset")) == "results"
    ):
        from lt3d.convert.coco import images_file
        from lt3d.files import check_file_output as check

        check(images_file(output), [input, image_map], overwrite)  # the results' images file beside it
    written = write_table(table, output, to_fmt, coco_kind=coco_kind)
    typer.echo(f"wrote {output}: {len(table)} {table.kind.value} rows, {len(table.sample_list())} samples")
    from lt3d.convert.formats import Fmt

    if written is Fmt.coco and (coco_kind or ("results" if table.has("score") else "dataset")) == "results":
        from lt3d.convert.coco import images_file

        typer.echo(f"wrote {images_file(output)}: its images and categories (read the results back with --image-map)")


def _brief_provenance(entry: dict[str, Any]) -> dict[str, Any]:
    def brief(record: Any) -> Any:
        if isinstance(record, dict) and isinstance(record.get("samples"), list):
            return {
                **{k: v for k, v in record.items() if k != "samples"},
                "samples": f"{len(record['samples'])} tokens (sha256 {str(record.get('samples_sha256', ''))[:16]}...)",
            }
        return record

    out = dict(entry)
    if "training" in out:
        out["training"] = brief(out["training"])
    if isinstance(out.get("evidence_training"), list):
        out["evidence_training"] = [brief(r) for r in out["evidence_training"]]
    return out


@app.command()
def info(
    table_path: Annotated[Path, typer.Argument(metavar="TABLE", help="A table (Parquet, nuScenes JSON, AV2 feather).")],
    *,
    json_out: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")] = False,
    kind: Annotated[Kind | None, typer.Option(help=KIND_HELP)] = None,
    taxonomy: Annotated[str | None, typer.Option(help=TAXONOMY_HELP)] = None,
) -> None:
    """Kind, frame, taxonomy, rows, samples, boxes per class, score quantiles and provenance."""
    import numpy as np

    from lt3d.tables.gt_dir import CAMERAS_FILE, GT_FILE

    if table_path.is_dir() and ((table_path / GT_FILE).is_file() or (table_path / CAMERAS_FILE).is_file()):
        tables = ", ".join(sorted(p.name for p in table_path.glob("*.parquet")))
        raise LT3DError(f"{table_path}: a GT folder; give one of its tables ({tables})")
    table = read_table(table_path, taxonomy=taxonomy, kind=kind.value if kind else None)
    summary: dict[str, Any] = {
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
    # A training record lists every training sample (tens of KB): shown as its count and digest.
    summary["provenance"] = [_brief_provenance(entry) for entry in table.provenance]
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
    kind: Annotated[Kind | None, typer.Option(help=KIND_HELP)] = None,
    taxonomy: Annotated[str | None, typer.Option(help=TAXONOMY_HELP)] = None,
) -> None:
    """Check tables against the schema; print every problem, exit 1 if any."""
    failures: list[str] = []
    for path in tables:
        try:
            table = read_table(path, taxonomy=taxonomy, kind=kind.value if kind else None)
        except LT3DError as exc:
            failures.extend(exc.problems)
            continue
        typer.echo(f"ok: {path} ({table.kind.value}, {len(table)} rows)")
    if failures:
        raise LT3DError(f"{len(failures)} problem(s) found", failures)

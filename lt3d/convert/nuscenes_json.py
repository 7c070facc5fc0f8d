"""nuScenes detection results JSON <-> Boxes3D tables (global frame).

The JSON layout: ``{"meta": {...}, "results": {sample_token: [box, ...]}}`` with each box holding
``translation`` (x, y, z, m, global, box centre), ``size`` (w, l, h), ``rotation`` (w, x, y, z),
``velocity`` (vx, vy), ``detection_name``, ``detection_score`` and ``attribute_name``. Sample
order, box order, the full quaternion and the ``meta`` block are preserved, so a JSON -> Parquet ->
JSON round trip is lossless up to float32 storage of size, velocity and score.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from lt3d.data.nuscenes_records import gc_paused, stack_floats
from lt3d.errors import LT3DError, summarise_items
from lt3d.files import write_text
from lt3d.geometry import quat_to_yaw
from lt3d.tables.schema import QUAT_WXYZ_COLS, Frame, TableKind
from lt3d.tables.table import Table, table_from_columns, table_quaternions
from lt3d.tables.validate import raise_if_problems, validate_arrow
from lt3d.taxonomy import infer_taxonomy, load_taxonomy

_BOX_KEYS = ("translation", "size", "rotation", "detection_name", "detection_score")


def _load_json(path: Path) -> dict[str, Any]:
    """The document, refusing duplicate keys (a sample given twice: json keeps only the last)."""
    if not path.is_file():
        raise LT3DError(f"{path}: no such file")
    duplicates: list[str] = []

    def pairs(items: list[tuple[str, object]]) -> dict[str, Any]:
        out = dict(items)
        if len(out) != len(items):
            counts = Counter(k for k, _ in items)
            duplicates.extend(k for k, n in counts.items() if n > 1)
        return out

    try:
        with path.open() as fh:
            doc = json.load(fh, object_pairs_hook=pairs)
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LT3DError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("results"), dict):
        raise LT3DError(f"{path}: not a nuScenes results file (no 'results' object)")
    if duplicates:
        raise LT3DError(
            f"{path}: duplicate key(s) {summarise_items(sorted(set(duplicates)))} (a sample or a box "
            "field given twice; JSON readers keep only the last)"
        )
    return doc


def _box_problem(box: object) -> str | None:
    """What is wrong with one results box, or None."""
    if not isinstance(box, dict):
        return f"is not an object (a JSON {type(box).__name__})"
    missing = [k for k in _BOX_KEYS if k not in box]
    if missing:
        return "missing " + ", ".join(missing)
    for key, n in (("translation", 3), ("size", 3), ("rotation", 4), ("velocity", 2)):
        value = box.get(key)
        if key == "velocity" and value is None:
            continue
        if not isinstance(value, list) or len(value) != n:
            return f"'{key}' is not a list of {n} numbers ({json.dumps(value)[:40]})"
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return f"'{key}' has a non-numeric entry ({json.dumps(value)[:40]})"
    if not isinstance(box["detection_name"], str):
        return f"'detection_name' is not a string ({json.dumps(box['detection_name'])[:40]})"
    score = box["detection_score"]
    if not isinstance(score, (int, float)) or isinstance(score, bool):
        return f"'detection_score' is not a number ({json.dumps(score)[:40]})"
    attribute = box.get("attribute_name")
    if attribute is not None and not isinstance(attribute, str):
        return f"'attribute_name' is not a string ({json.dumps(attribute)[:40]})"
    return None


class _Box(msgspec.Struct, gc=False):  # gc=False: no GC tracking of a million small objects
    translation: tuple[float, float, float]
    size: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    detection_name: str
    detection_score: float
    velocity: tuple[float, float] | None = None
    attribute_name: str | None = None


class _Results(msgspec.Struct):
    results: dict[str, list[_Box]]
    meta: dict[str, Any] = {}


def _fast_columns(path: Path) -> tuple[dict[str, Any], tuple[str, ...], dict[str, Any]] | None:
    """(columns, sample tokens, meta) decoded and type-checked by msgspec, or None when the file
    needs the tolerant path (NaN literals, malformed boxes: that path names every problem).
    """
    try:
        raw = path.read_bytes()
        doc = msgspec.json.decode(raw, type=_Results)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    except OSError as exc:
        raise LT3DError(f"{path}: not a readable JSON file ({exc})") from None
    boxes = [b for bs in doc.results.values() for b in bs]
    if raw.count(b'"detection_name"') != len(boxes):
        return None  # boxes lost to a sample key given twice (decoders keep the last): the tolerant path names it
    counts = [len(bs) for bs in doc.results.values()]
    tokens = np.repeat(np.asarray(list(doc.results), dtype=object), counts) if boxes else np.zeros(0, dtype=object)
    nan2 = (math.nan, math.nan)
    n = len(boxes)

    return (
        {
            "tokens": tokens,
            "names": [b.detection_name for b in boxes],
            "scores": np.fromiter((b.detection_score for b in boxes), np.float64, count=n),
            "attrs": [b.attribute_name or None for b in boxes],
            "trans": stack_floats((b.translation for b in boxes), 3, n),
            "size": stack_floats((b.size for b in boxes), 3, n),
            "rot": stack_floats((b.rotation for b in boxes), 4, n),
            "vel": stack_floats((b.velocity or nan2 for b in boxes), 2, n),
        },
        tuple(doc.results),
        doc.meta,
    )


def read_nuscenes_results(path: str | Path, taxonomy: str | None = None) -> Table:
    """Read a nuScenes results JSON into a validated Boxes3D table (frame ``global``).

    ``taxonomy`` None: the built-in taxonomy containing all the file's labels (``nuscenes-lt3d``
    first; a 10-class file as mmdetection3d writes it is ``nuscenes``).

    Raises:
        LT3DError: unreadable file, boxes missing keys or with wrong lengths, NaN coordinates,
            unknown class names (all problems listed, one line each).
    """
    path = Path(path)
    if not path.is_file():
        raise LT3DError(f"{path}: no such file")
    with gc_paused():  # a million decoded boxes (see gc_paused)
        fast = _fast_columns(path)
        if fast is not None:
            cols, sample_tokens, meta = fast
            return _results_table(path, taxonomy, cols, sample_tokens, meta)
    doc = _load_json(path)
    results = doc["results"]
    problems: list[str] = []
    tokens, names, attrs, scores = [], [], [], []
    trans, size, rot, vel = [], [], [], []
    for sample_token, boxes in results.items():
        if not isinstance(boxes, list):
            problems.append(f"{path}: results['{sample_token}'] is not a list")
            continue
        for i, box in enumerate(boxes):
            what = _box_problem(box)
            if what is not None:
                problems.append(f"{path}: sample {sample_token} box {i}: {what}")
                continue
            tokens.append(sample_token)
            names.append(box["detection_name"])
            scores.append(box["detection_score"])
            attrs.append(box.get("attribute_name") or None)
            trans.append(box["translation"])
            size.append(box["size"])
            rot.append(box["rotation"])
            velocity = box.get("velocity")
            vel.append(velocity if velocity is not None else [math.nan, math.nan])
    raise_if_problems(problems, str(path))
    cols = {
        "tokens": np.asarray(tokens, dtype=object),
        "names": names,
        "scores": scores,
        "attrs": attrs,
        "trans": trans,
        "size": size,
        "rot": rot,
        "vel": vel,
    }
    return _results_table(path, taxonomy, cols, tuple(results.keys()), doc.get("meta", {}))


def _results_table(
    path: Path, taxonomy: str | None, cols: dict[str, Any], sample_tokens: tuple[str, ...], meta: dict[str, Any]
) -> Table:
    if taxonomy is None:
        taxonomy = infer_taxonomy(set(cols["names"]), str(path)) if len(cols["names"]) else "nuscenes-lt3d"
    try:
        trans_a = np.asarray(cols["trans"], dtype=np.float64).reshape(-1, 3)
        size_a = np.asarray(cols["size"], dtype=np.float64).reshape(-1, 3)
        rot_a = np.asarray(cols["rot"], dtype=np.float64).reshape(-1, 4)
        vel_a = np.asarray(cols["vel"], dtype=np.float64).reshape(-1, 2)
        score_a = np.asarray(cols["scores"], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LT3DError(f"{path}: a box has a non-numeric translation/size/rotation/velocity/score ({exc})") from None
    columns = {
        "sample_token": cols["tokens"],
        "label": np.asarray(cols["names"], dtype=object),
        "score": score_a,
        "x": trans_a[:, 0],
        "y": trans_a[:, 1],
        "z": trans_a[:, 2],
        "length": size_a[:, 1],
        "width": size_a[:, 0],
        "height": size_a[:, 2],
        "yaw": quat_to_yaw(rot_a) if len(rot_a) else np.zeros(0),
        "vx": vel_a[:, 0],
        "vy": vel_a[:, 1],
        "attribute": np.asarray(cols["attrs"], dtype=object),
        **{c: rot_a[:, i] for i, c in enumerate(QUAT_WXYZ_COLS)},
    }
    table = table_from_columns(
        columns,
        TableKind.BOXES3D,
        frame=Frame.GLOBAL,
        taxonomy=taxonomy,
        provenance=({"tool": "convert", "from": "nuscenes-json", "source": str(path)},),
        samples=sample_tokens,
        extra={"nuscenes_meta": meta},
    )
    data, problems = validate_arrow(table.data, TableKind.BOXES3D, str(path), load_taxonomy(taxonomy))
    raise_if_problems(problems, str(path))
    return Table(data, table.kind, table.frame, table.taxonomy, table.provenance, table.samples, table.extra)


def to_nuscenes_results(table: Table) -> dict[str, Any]:
    """A Boxes3D table (frame global, or undeclared as in a plain Parquet file) -> the nuScenes
    results document.
    """
    if table.frame is not None and table.frame is not Frame.GLOBAL:
        raise LT3DError(f"nuScenes results are in the global frame; this table is in the {table.frame.value} frame")
    quat = table_quaternions(table)
    trans = np.stack([table.col(c) for c in ("x", "y", "z")], axis=1).astype(np.float64)
    size = np.stack([table.col(c) for c in ("width", "length", "height")], axis=1).astype(np.float64)
    vel = np.stack([table.col("vx"), table.col("vy")], axis=1).astype(np.float64)
    scores = table.col("score").astype(np.float64) if table.has("score") else np.full(len(table), -1.0)
    attrs = table.col("attribute") if table.has("attribute") else np.full(len(table), None, dtype=object)
    labels, tokens = table.col("label"), table.col("sample_token")
    results: dict[str, list[Any]] = {t: [] for t in table.sample_list()}
    for i in range(len(table)):
        results.setdefault(tokens[i], []).append(
            {
                "sample_token": tokens[i],
                "translation": trans[i].tolist(),
                "size": size[i].tolist(),
                "rotation": quat[i].tolist(),
                "velocity": vel[i].tolist(),
                "detection_name": labels[i],
                "detection_score": float(scores[i]),
                "attribute_name": attrs[i] or "",
            }
        )
    meta = table.extra.get("nuscenes_meta") or modality_meta(table.provenance)
    return {"meta": meta, "results": results}


# The bundled detectors' modalities, for tables written before `detect` recorded its own.
DETECTOR_MODALITY = {"centerpoint": "lidar", "pointpillars": "lidar", "fcos3d": "camera", "centernet2": "camera"}
# Stages whose output scores or boxes depend on camera detections (RGB 3D or 2D evidence).
CAMERA_STAGES = ("filter", "rescore", "latefusion")


def modality_meta(provenance: tuple[dict[str, Any], ...]) -> dict[str, Any]:
    """The nuScenes results ``meta`` block from a table's provenance: ``use_camera`` when a camera
    detector made it or a stage fused camera evidence into it, ``use_lidar`` when a LiDAR detector
    made it (or nothing says otherwise: a table of unknown origin is taken for a LiDAR one).
    """
    lidar = camera = False
    for entry in provenance:
        kind = entry.get("modality") or DETECTOR_MODALITY.get(str(entry.get("detector", "")))
        lidar |= kind == "lidar"
        camera |= kind == "camera" or entry.get("stage") in CAMERA_STAGES
        for stage in entry.get("stages", ()) if isinstance(entry.get("stages"), list) else ():
            camera |= isinstance(stage, dict) and stage.get("stage") in CAMERA_STAGES
    if not lidar and not camera:
        lidar = True
    return {"use_camera": camera, "use_lidar": lidar, "use_radar": False, "use_map": False, "use_external": False}


def write_nuscenes_results(table: Table, path: str | Path) -> None:
    write_text(path, json.dumps(to_nuscenes_results(table)))

"""COCO-style 2D detections <-> Boxes2D tables.

In: a COCO results list ``[{"image_id", "category_id", "bbox": [x, y, w, h], "score"}, ...]``, or a
COCO dataset object whose ``annotations`` carry scores (what ``write_coco`` writes). Image ids become
(sample token, camera) through the file's own ``images`` list or an image map: a JSON object
``{"<image_id>": {"sample_token": ..., "camera": ...}}`` (or ``[token, camera]`` pairs), or any COCO
dataset JSON with ``images`` (and ``categories``), such as mmdetection3d's nuScenes mono3d COCO file
(its images hold ``token`` and ``cam_name``). Category ids are resolved through ``categories`` when
known, else they index the taxonomy's classes (as the text layout does).

Out: a COCO dataset object — ``images`` (one per sample and camera, with ``sample_token`` and
``camera``), ``categories`` (the taxonomy's classes, ids from 1) and ``annotations`` (the
detections, with ``score``) — that pycocotools loads as it is and this reader reads back.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lt3d.convert.boxes2d import finish_boxes2d, labels_from_ids
from lt3d.errors import LT3DError, summarise_items
from lt3d.tables.schema import TableKind
from lt3d.tables.table import Table, table_from_columns

if TYPE_CHECKING:
    from lt3d.tables.gt_dir import GTDir
    from lt3d.taxonomy import Taxonomy
from lt3d.taxonomy import load_taxonomy

_CAMERA_IN_PATH = re.compile(r"(?:^|/)(CAM_[A-Z_]+|ring_[a-z_]+|stereo_[a-z_]+)(?:/|__|$)")


def _load(path: Path, what: str) -> Any:
    if not path.is_file():
        raise LT3DError(f"{path}: no such file")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LT3DError(f"{path}: not a readable {what} JSON ({exc})") from None


# The camera of an image in a plain COCO dataset, which knows no sample tokens or cameras: each
# image is its own sample (token ``coco-<image id>``) seen by this one camera.
PLAIN_COCO_CAMERA = "image"


def _image_key(
    image: dict[str, Any], where: str, plain: bool = False, by_file: dict[str, Any] | None = None
) -> tuple[str, str]:
    """(sample token, camera) of a COCO ``images`` entry; an image named only by its file (the
    nuScenes ``samples/CAM_*/...jpg`` path mmdetection writes) through ``by_file`` (file base name
    -> key, from a cameras table's ``image_path``); with ``plain``, an image that names neither is
    sample ``coco-<id>`` of camera ``image``.
    """
    token = image.get("sample_token", image.get("token"))
    camera = image.get("camera", image.get("cam_name"))
    if token is None and by_file and isinstance(image.get("file_name"), str):
        found = by_file.get(Path(image["file_name"]).name)
        if found is not None:
            result: tuple[str, str] = found
            return result
    if camera is None and isinstance(image.get("file_name"), str):
        found = _CAMERA_IN_PATH.search(image["file_name"])
        camera = found.group(1) if found else None
    if plain and token is None and camera is None:
        return f"coco-{image.get('id')}", PLAIN_COCO_CAMERA
    if not isinstance(token, str) or not isinstance(camera, str):
        raise LT3DError(
            f"{where}: image {image.get('id')!r} names no sample token and camera (expected "
            "'sample_token'/'token' and 'camera'/'cam_name', or a CAM_* folder in 'file_name')"
        )
    return token, camera


def _image_map(
    doc: Any, where: str, plain: bool = False, by_file: dict[str, Any] | None = None
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """({image id: (token, camera)}, {category id: name} or None) from a map or a COCO dataset
    (``plain``: images of a plain COCO dataset become their own samples; ``by_file``: file base
    name -> key, ``_image_key``).
    """
    if isinstance(doc, dict) and isinstance(doc.get("images"), list):
        images = {}
        for image in doc["images"]:
            if not isinstance(image, dict) or "id" not in image:
                raise LT3DError(f"{where}: an 'images' entry is not an object with an 'id'")
            images[image["id"]] = _image_key(image, where, plain, by_file)
        categories = None
        if isinstance(doc.get("categories"), list):
            categories = {c["id"]: c["name"] for c in doc["categories"] if isinstance(c, dict) and "id" in c}
        return images, categories
    if isinstance(doc, dict):
        images = {}
        for key, value in doc.items():
            if isinstance(value, dict):
                value = (value.get("sample_token"), value.get("camera"))
            if not (isinstance(value, (list, tuple)) and len(value) == 2 and all(isinstance(v, str) for v in value)):
                raise LT3DError(
                    f"{where}: image {key!r} maps to {json.dumps(value)[:60]}, expected "
                    '{"sample_token": ..., "camera": ...}'
                )
            images[key] = tuple(value)
        return images, None
    raise LT3DError(
        f"{where}: an image map is a JSON object (image id -> sample token and camera) or a COCO dataset with 'images'"
    )


def taxonomy_label(name: str, tax: Taxonomy, unknown: str = "") -> str:
    """A COCO category name as a class of ``tax``: itself, or what the taxonomy's category map maps
    a raw dataset category to; ``unknown`` for a name that is neither (the taxonomy drops it).
    """
    return name if name in tax.classes else tax.category_map.get(name, unknown)


def image_files(cameras: Table | None) -> dict[str, tuple[str, str]]:
    """File base name -> (sample token, camera) from a cameras table's ``image_path`` column."""
    if cameras is None or not cameras.has("image_path"):
        return {}
    paths = np.asarray(cameras.col("image_path"), dtype=object)
    tokens = np.asarray(cameras.col("sample_token")).astype(str)
    names = np.asarray(cameras.col("camera")).astype(str)
    return {Path(str(p)).name: (t, c) for p, t, c in zip(paths, tokens, names) if p}


def read_coco_detections(
    path: str | Path,
    taxonomy: str = "nuscenes-lt3d",
    image_map: str | Path | None = None,
    *,
    plain_images: bool = False,
    cameras: Table | None = None,
) -> Table:
    """Read COCO-style 2D detections into a validated Boxes2D table (see the module docstring).

    Raises:
        LT3DError: unreadable file, a detection that is not ``{image_id, category_id, bbox, score}``,
            an image id with no (sample token, camera), an unknown category.
    """
    path = Path(path)
    doc = _load(path, "COCO detections")
    dets = doc.get("annotations") if isinstance(doc, dict) else doc
    if not isinstance(dets, list):
        raise LT3DError(f"{path}: not COCO detections (a list of detections, or an object with 'annotations')")
    by_file = image_files(cameras)
    images, categories = _image_map(doc, str(path), by_file=by_file) if isinstance(doc, dict) else ({}, None)
    if image_map is not None:
        mapped, mapped_categories = _image_map(
            _load(Path(image_map), "image map"), str(image_map), plain_images, by_file
        )
        images = {**images, **mapped}
        categories = categories or mapped_categories
    # Image ids are ints in COCO files and strings in JSON object keys: match either way.
    images.update({str(k): v for k, v in list(images.items())})
    tokens, cams, cat_ids, boxes, scores, missing = [], [], [], [], [], set()
    for i, det in enumerate(dets):
        ok = isinstance(det, dict) and {"image_id", "category_id", "bbox", "score"} <= set(det)
        bbox = det.get("bbox") if ok else None
        if not ok or not (isinstance(bbox, list) and len(bbox) == 4):
            raise LT3DError(f"{path}: detection {i} is not {{image_id, category_id, bbox: [x, y, w, h], score}}")
        key = images.get(det["image_id"], images.get(str(det["image_id"])))
        if key is None:
            missing.add(str(det["image_id"]))
            continue
        tokens.append(key[0])
        cams.append(key[1])
        cat_ids.append(det["category_id"])
        boxes.append(bbox)
        scores.append(det["score"])
    if missing:
        raise LT3DError(
            f"{path}: image id(s) {summarise_items(sorted(missing))} have no sample token and camera "
            "(give `image_map`: a JSON image map or the COCO dataset file with 'images', whose images "
            "name a sample token or a file of the cameras table)"
        )
    try:
        xywh = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        score = np.asarray(scores, dtype=np.float64)
    except (TypeError, ValueError):
        raise LT3DError(f"{path}: a detection has a non-numeric bbox or score") from None
    if categories is not None:
        unknown = sorted({str(c) for c in cat_ids if c not in categories})
        if unknown:
            raise LT3DError(f"{path}: category id(s) {summarise_items(unknown)} are not in the file's categories")
        # raw dataset categories (human.pedestrian.adult, ...) through the taxonomy's category map;
        # a name that is neither a class nor mapped stays as it is, and the label check names it
        tax = load_taxonomy(taxonomy)
        labels = np.asarray([taxonomy_label(categories[c], tax, unknown=categories[c]) for c in cat_ids], dtype=object)
    else:
        labels = labels_from_ids(np.asarray(cat_ids, dtype=np.int64), taxonomy, str(path))
    cols = {
        "sample_token": np.asarray(tokens, dtype=object),
        "camera": np.asarray(cams, dtype=object),
        "label": labels,
        "score": score,
        "x1": xywh[:, 0],
        "y1": xywh[:, 1],
        "x2": xywh[:, 0] + xywh[:, 2],
        "y2": xywh[:, 1] + xywh[:, 3],
    }
    return finish_boxes2d(cols, str(path), taxonomy)


def to_coco(table: Table) -> dict[str, Any]:
    """A Boxes2D table -> a COCO dataset object with scored annotations (see the module docstring)."""
    if table.kind is not TableKind.BOXES2D:
        raise LT3DError(f"COCO output holds 2D detections; this is a {table.kind.value} table")
    classes = load_taxonomy(table.taxonomy or "nuscenes-lt3d").classes
    tokens = table.data.column("sample_token").to_pylist()
    cameras = table.data.column("camera").to_pylist()
    image_ids: dict[tuple[str, str], int] = {}
    for key in zip(tokens, cameras):
        image_ids.setdefault(key, len(image_ids) + 1)
    category = {c: i + 1 for i, c in enumerate(classes)}
    x1, y1, x2, y2 = (table.col(c).astype(np.float64) for c in ("x1", "y1", "x2", "y2"))
    score = table.col("score").astype(np.float64)
    annotations = [
        {
            "id": i + 1,
            "image_id": image_ids[(t, c)],
            "category_id": category[lab],
            "bbox": [float(x1[i]), float(y1[i]), float(x2[i] - x1[i]), float(y2[i] - y1[i])],
            "area": float((x2[i] - x1[i]) * (y2[i] - y1[i])),
            "iscrowd": 0,
            "score": float(score[i]),
        }
        for i, (t, c, lab) in enumerate(zip(tokens, cameras, table.data.column("label").to_pylist()))
    ]
    return {
        "info": {"description": "lt3d-fuse Boxes2D detections", "taxonomy": table.taxonomy},
        "images": [
            {"id": i, "file_name": f"{c}/{t}", "sample_token": t, "camera": c} for (t, c), i in image_ids.items()
        ],
        "categories": [{"id": i, "name": c} for c, i in category.items()],
        "annotations": annotations,
    }


COCO_KINDS = ("results", "dataset")


def images_file(path: str | Path) -> Path:
    """Where a results list's images (the image map it needs) are written: ``X.images.json``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.images.json")


def write_coco(table: Table, path: str | Path, kind: str | None = None) -> list[Path]:
    """Write a Boxes2D table as COCO: ``kind`` "results" (the default for a table with scores) is
    the list pycocotools' ``loadRes`` takes, with its images and categories beside it in
    ``images_file(path)`` (give that as ``image_map`` to read it back); "dataset" is one COCO
    dataset object whose annotations carry the scores. Returns the paths written.
    """
    from lt3d.files import write_text

    kind = kind or ("results" if table.has("score") else "dataset")
    if kind not in COCO_KINDS:
        raise LT3DError(f"`coco_kind`: expected one of {', '.join(COCO_KINDS)}, got {kind!r}")
    doc = to_coco(table)
    if kind == "dataset":
        write_text(path, json.dumps(doc))
        return [Path(path)]
    if not table.has("score"):
        raise LT3DError("COCO results need scores; this table has none (write it with `coco_kind='dataset'`)")
    results = [
        {"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": a["score"]}
        for a in doc["annotations"]
    ]
    images = {k: v for k, v in doc.items() if k != "annotations"}
    write_text(images_file(path), json.dumps(images))
    write_text(path, json.dumps(results))
    return [Path(path), images_file(path)]


def read_coco_ground_truth(path: str | Path, taxonomy: str = "nuscenes-lt3d") -> GTDir:
    """A COCO dataset JSON (``images`` with ``width``/``height``, ``annotations``, ``categories``)
    as a 2D GT folder: ``GTDir(gt=None, frames=None, cameras=..., gt2d=...)`` for ``evaluate_2d``.

    An image that names a sample token and camera (mmdetection3d's nuScenes files, ours) keeps
    them; a plain COCO image is sample ``coco-<id>`` of camera ``image``. Category names are the
    taxonomy's classes or raw categories its ``category_map`` maps; annotations of categories it
    drops are dropped. Crowd annotations (``iscrowd: 1``), which pycocotools treats as ignore
    regions, are refused: this evaluator has no ignore regions.
    """
    from lt3d.data.frames import cameras_table
    from lt3d.tables.gt_dir import GTDir

    path = Path(path)
    doc = _load(path, "COCO ground truth")
    if not (
        isinstance(doc, dict)
        and isinstance(doc.get("images"), list)
        and isinstance(doc.get("annotations"), list)
        and isinstance(doc.get("categories"), list)
    ):
        raise LT3DError(f"{path}: not a COCO dataset (an object with 'images', 'annotations' and 'categories')")
    images, categories = _image_map(doc, str(path), plain=True)
    tax = load_taxonomy(taxonomy)
    names = {cid: taxonomy_label(name, tax) for cid, name in (categories or {}).items()}
    sizes = []
    for image in doc["images"]:
        w, h = image.get("width"), image.get("height")
        if not (isinstance(w, (int, float)) and isinstance(h, (int, float)) and w > 0 and h > 0):
            raise LT3DError(f"{path}: image {image.get('id')!r} has no positive 'width' and 'height'")
        sizes.append((w, h))
    keys = [images[image["id"]] for image in doc["images"]]
    if len(set(keys)) != len(keys):
        raise LT3DError(f"{path}: two images name the same sample token and camera")
    n = len(keys)
    cameras = cameras_table(
        [k[0] for k in keys],
        [k[1] for k in keys],
        np.asarray(sizes).reshape(-1, 2),
        np.tile(np.eye(3), (n, 1, 1)),
        np.tile(np.eye(4), (n, 1, 1)),
        None,
        {"tool": "convert", "from": "coco", "source": str(path)},
    )
    rows: dict[str, list[Any]] = {"sample_token": [], "camera": [], "label": [], "x1": [], "y1": [], "x2": [], "y2": []}
    for i, ann in enumerate(doc["annotations"]):
        ok = isinstance(ann, dict) and {"image_id", "category_id", "bbox"} <= set(ann)
        bbox = ann.get("bbox") if ok else None
        if not ok or not (isinstance(bbox, list) and len(bbox) == 4):
            raise LT3DError(f"{path}: annotation {i} is not {{image_id, category_id, bbox: [x, y, w, h]}}")
        if ann.get("iscrowd", 0):
            raise LT3DError(f"{path}: annotation {i} is a crowd region (iscrowd 1); crowd regions are not supported")
        if ann["image_id"] not in images:
            raise LT3DError(f"{path}: annotation {i} names image {ann['image_id']!r}, which 'images' lacks")
        if ann["category_id"] not in names:
            raise LT3DError(f"{path}: annotation {i} names category {ann['category_id']!r}, which 'categories' lacks")
        label = names[ann["category_id"]]
        if not label:
            continue
        token, camera = images[ann["image_id"]]
        x, y, w, h = (float(v) for v in bbox)
        for key, value in zip(rows, (token, camera, label, x, y, x + w, y + h)):
            rows[key].append(value)
    if doc["annotations"] and not rows["label"]:
        raise LT3DError(
            f"{path}: none of the categories ({summarise_items(sorted(set((categories or {}).values())))}) "
            f"is a class of taxonomy '{taxonomy}' or a raw category its category map maps"
        )
    cols = {
        k: np.asarray(v, dtype=object if k in ("sample_token", "camera", "label") else np.float64)
        for k, v in rows.items()
    }
    table = table_from_columns(
        cols,
        TableKind.BOXES2D,
        taxonomy=taxonomy,
        provenance=({"tool": "convert", "from": "coco", "source": str(path)},),
    )
    from lt3d.tables.validate import raise_if_problems, validate_arrow

    _, problems = validate_arrow(table.data, TableKind.BOXES2D, str(path), tax, gt=True)
    raise_if_problems(problems, str(path))
    return GTDir(gt=None, frames=None, cameras=cameras, gt2d=table)

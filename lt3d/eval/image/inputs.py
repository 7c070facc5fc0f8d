"""2D GT and predictions as arrays over the GT_DIR's images, with the input checks.

The evaluated images are the (sample, camera) rows of ``cameras.parquet``, in (sample token,
camera) order; that order is the image order of the COCO protocol (its sorted image ids), so
score ties break as pycocotools breaks them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from lt3d.taxonomy import Taxonomy

from dataclasses import dataclass

import numpy as np

from lt3d.cameras.rig import CameraRig, camera_rows
from lt3d.errors import LT3DError, summarise_items
from lt3d.tables.schema import BOX2D_COLS, TableKind
from lt3d.tables.table import Table, column_codes, covered_samples, unique_strings
from lt3d.tables.validate import raise_if_problems, validate_arrow

# Predicted boxes may overhang the image by this much (resampling round-off), pixels.
IMAGE_SLACK_PX = 0.5


@dataclass(frozen=True)
class ImageBoxes:
    """One side's boxes. ``image`` indexes ``ImageInputs.images``; ``label`` the class list;
    ``xyxy`` (N,4) float64 pixels; ``score`` (N,) float64 (GT: 0); ``order`` (N,) input row.
    """

    image: np.ndarray
    label: np.ndarray
    xyxy: np.ndarray
    score: np.ndarray
    order: np.ndarray

    def __len__(self) -> int:
        return len(self.image)


@dataclass(frozen=True)
class ImageInputs:
    """Images (``sample|camera`` keys in protocol order), their camera names, the classes, GT and predictions."""

    images: tuple[str, ...]
    image_camera: np.ndarray
    cameras: tuple[str, ...]
    classes: tuple[str, ...]
    gt: ImageBoxes
    pred: ImageBoxes


def _arrays(table: Table, image: np.ndarray, classes: tuple[str, ...], scored: bool) -> ImageBoxes:
    xyxy = np.stack([table.col(c).astype(np.float64) for c in BOX2D_COLS], axis=1).reshape(-1, 4)
    score = table.col("score").astype(np.float64) if scored else np.zeros(len(table))
    return ImageBoxes(image, column_codes(table, "label", classes), xyxy, score, np.arange(len(table)))


def _check_boxes(table: Table, rig: CameraRig, rows: np.ndarray, what: str) -> None:
    xyxy = np.stack([table.col(c).astype(np.float64) for c in BOX2D_COLS], axis=1).reshape(-1, 4)
    inverted = (xyxy[:, 2] < xyxy[:, 0]) | (xyxy[:, 3] < xyxy[:, 1])
    if inverted.any():
        bad = [str(i) for i in np.flatnonzero(inverted)]
        raise LT3DError(f"{what}: {len(bad)} box(es) with x2 < x1 or y2 < y1 (rows {summarise_items(bad)})")
    wh = rig.wh[rows]
    outside = ((xyxy[:, :2] < -IMAGE_SLACK_PX) | (xyxy[:, 2:] > wh + IMAGE_SLACK_PX)).any(axis=1)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        raise LT3DError(
            f"{what}: {int(outside.sum())} box(es) outside their image (first: row {i}, box "
            f"{np.round(xyxy[i], 1).tolist()} in a {int(wh[i, 0])}x{int(wh[i, 1])} image)"
        )


def check_prediction_samples(pred: Table, gt_samples: tuple[str, ...], allow_missing_samples: bool = False) -> int:
    """How many GT samples the predictions do not cover; refuses them unless ``allow_missing_samples``.

    A sample is covered when the predictions declare it (their samples list, which a detector
    writes for every sample it ran on, empty ones included) or hold a box of it. Scoring a table
    that covers half the GT would halve the recall and look like a weak detector, so it is one
    line, as in ``eval``. Returns the count of missing samples (0 when all are covered).
    """
    covered = set(covered_samples(pred))
    missing = [t for t in gt_samples if t not in covered]
    if missing and not allow_missing_samples:
        raise LT3DError(
            f"predictions: {len(missing)} of the GT's {len(gt_samples)} sample(s) are missing from "
            f"them: {summarise_items(missing)}; pass `allow_missing_samples=True` to treat them as empty"
        )
    return len(missing)


def prepare_image_inputs(
    gt2d: Table, pred: Table, cameras: Table, classes: tuple[str, ...], taxonomy: Taxonomy | None = None
) -> ImageInputs:
    """Check both tables against the GT_DIR's images and the classes; arrays for matching.

    Raises ``LT3DError`` (one line) for a prediction on a camera the GT does not have, on an image
    (sample, camera) the GT lacks, with an unknown label, NaN coordinates, x2 < x1, or a box
    outside its image.
    """
    for table, what in ((gt2d, "gt2d"), (pred, "predictions")):
        if table.kind is not TableKind.BOXES2D:
            raise LT3DError(f"{what}: expected a boxes2d table, got {table.kind.value}")
        _, problems = validate_arrow(table.data, TableKind.BOXES2D, what, taxonomy, gt=what == "gt2d")
        raise_if_problems(problems, what)
    if not pred.has("score"):
        raise LT3DError("predictions: missing column 'score'")
    rig = CameraRig.from_table(cameras)
    known_cams = sorted(set(rig.cameras))
    unknown = sorted(set(unique_strings(pred, "camera")) - set(known_cams))
    if unknown:
        raise LT3DError(
            f"predictions: camera(s) {summarise_items(unknown)} are not cameras of the GT "
            f"(known: {', '.join(known_cams)})"
        )
    sides = []
    for table, what in ((gt2d, "gt2d"), (pred, "predictions")):
        rows = camera_rows(table, rig)
        if (rows < 0).any():
            bad = sorted(
                {
                    f"{s} / {c}"
                    for s, c, r in zip(
                        table.data.column("sample_token").to_pylist(), table.data.column("camera").to_pylist(), rows
                    )
                    if r < 0
                }
            )
            raise LT3DError(f"{what}: {len(bad)} image(s) not in the GT's cameras.parquet: {summarise_items(bad)}")
        labels = column_codes(table, "label", classes)
        if (labels < 0).any():
            unknown_labels = sorted({str(v) for v, c in zip(table.data.column("label").to_pylist(), labels) if c < 0})
            raise LT3DError(f"{what}: labels not among the evaluated classes: {summarise_items(unknown_labels)}")
        _check_boxes(table, rig, rows, what)
        sides.append(_arrays(table, rows, classes, scored=what == "predictions"))
    # The rig's rows are sorted by sample token (stable in the cameras table's order); COCO's image
    # order is by (sample, camera): rank the rows that way.
    keys = np.asarray(rig.keys, dtype=object)
    by_image = np.lexsort(
        (np.asarray(rig.cameras, dtype=str), np.asarray([k.split("|", 1)[0] for k in keys], dtype=str))
    )
    rank = np.empty(len(keys), np.int64)
    rank[by_image] = np.arange(len(keys))
    images = tuple(keys[by_image])
    cam_names = tuple(known_cams)
    image_camera = np.array([cam_names.index(k.split("|", 1)[1]) for k in images], dtype=np.int64)
    gt_side, pred_side = (ImageBoxes(rank[s.image], s.label, s.xyxy, s.score, s.order) for s in sides)
    return ImageInputs(images, image_camera, cam_names, tuple(classes), gt_side, pred_side)

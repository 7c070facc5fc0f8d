"""The detection engine of the camera detectors: a checkpoint and a camera source in, one table out.

FCOS3D (Boxes3D output): each image's camera-frame boxes go to the output frame with the camera
pose, then NMS within each class across the sample's cameras (their fields of view overlap, so an
object seen by two cameras keeps one box, tagged with the camera that gave it). CenterNet2-lite
(Boxes2D output): each image's boxes are scaled back to the original image's pixels. Every sample
of the split is declared. Under torchrun the images are sharded across ranks and rank 0 writes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from lt3d.bev_iou import nms_per_class
from lt3d.detectors.contract import LoadedCheckpoint
from lt3d.detectors.data.image_dataset import ImageInferenceSet, collate_images
from lt3d.detectors.engine.detect import detect_sharded
from lt3d.detectors.ops.camera_boxes import boxes_from_camera
from lt3d.detectors.types import ATTRIBUTES
from lt3d.parallel import quiet_loader_worker_signals
from lt3d.tables.schema import BOX2D_COLS, TableKind
from lt3d.tables.table import Table, table_from_columns

if TYPE_CHECKING:
    from lt3d.detectors.data.camera_sources import CameraSource


def run_camera_model(
    model: Any,
    source: CameraSource,
    indices: list[int],
    device: torch.device,
    batch_size: int,
    workers: int,
    progress: Callable[[int, int], None] | None = None,
) -> dict[int, Any]:
    """Per image index: the model's detections (camera frame / input pixels)."""
    loader = torch.utils.data.DataLoader(
        ImageInferenceSet(source, indices),
        batch_size=batch_size,
        worker_init_fn=quiet_loader_worker_signals,
        num_workers=workers,
        collate_fn=collate_images,
    )
    out: dict[int, Any] = {}
    with torch.inference_mode():
        for batch in loader:
            batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
            raw = model(batch["image"])
            for i, det in zip(batch["index"].tolist(), model.detect(raw, batch)):
                out[i] = det
            if progress:
                progress(len(out), len(indices))
    return out


def boxes3d_table(
    dets: dict[int, Any],
    source: CameraSource,
    ck: LoadedCheckpoint,
    max_boxes: int,
    nms_iou: float,
    provenance: dict[str, Any],
) -> Table:
    """Per-image camera-frame boxes -> one Boxes3D table in the output frame, cross-camera NMS per sample."""
    classes = np.asarray(ck.taxonomy.classes, dtype=object)
    attr_names = np.asarray([*ATTRIBUTES, None], dtype=object)
    parts = []
    for s in range(len(source.sample_tokens)):
        rows = []
        for i in np.flatnonzero(source.image_sample == s):
            det = dets[int(i)]
            n = len(det.scores)  # every box scores at least the threshold (the model applied it)
            if not n:
                continue
            center, lwh, yaw, vel = boxes_from_camera(det.boxes, source.poses[i])
            rows.append(
                (
                    center,
                    lwh,
                    yaw,
                    vel,
                    det.scores,
                    det.labels,
                    det.attributes if det.attributes is not None else np.full(n, -1),
                    np.full(n, source.cameras[i], dtype=object),
                )
            )
        if not rows:
            continue
        center, lwh, yaw, vel, score, label, attr, cam = (np.concatenate(x) for x in zip(*rows))
        kept = nms_per_class(np.column_stack([center[:, :2], lwh[:, :2], yaw]), score, label, nms_iou)[:max_boxes]
        parts.append(
            {
                "sample_token": np.full(len(kept), source.sample_tokens[s], dtype=object),
                "label": classes[label[kept]],
                "score": score[kept],
                "x": center[kept, 0],
                "y": center[kept, 1],
                "z": center[kept, 2],
                "length": lwh[kept, 0],
                "width": lwh[kept, 1],
                "height": lwh[kept, 2],
                "yaw": yaw[kept],
                "vx": vel[kept, 0],
                "vy": vel[kept, 1],
                "camera": cam[kept],
                "attribute": attr_names[attr[kept]],
            }
        )
    keys = (
        "sample_token",
        "label",
        "score",
        "x",
        "y",
        "z",
        "length",
        "width",
        "height",
        "yaw",
        "vx",
        "vy",
        "camera",
        "attribute",
    )
    cols = {
        k: (
            np.concatenate([p[k] for p in parts])
            if parts
            else np.zeros(0, dtype=object if k in ("sample_token", "label", "camera", "attribute") else np.float64)
        )
        for k in keys
    }
    return table_from_columns(
        cols,
        TableKind.BOXES3D,
        frame=source.frame,
        taxonomy=ck.taxonomy.name,
        provenance=(provenance,),
        samples=tuple(source.sample_tokens),
    )


def boxes2d_table(
    dets: dict[int, Any], source: CameraSource, ck: LoadedCheckpoint, provenance: dict[str, Any]
) -> Table:
    """Per-image detections (input pixels) -> one Boxes2D table in each image's original pixels."""
    classes = np.asarray(ck.taxonomy.classes, dtype=object)
    parts = []
    for i in range(len(source)):
        det = dets[i]  # every box scores at least the threshold (the model applied it)
        n = len(det.scores)
        sx, sy = source.scale(i)
        boxes = det.boxes.astype(np.float64) / np.array([sx, sy, sx, sy])
        w, h = source.size_wh[i]
        boxes = np.clip(boxes, 0, [w, h, w, h])
        parts.append(
            {
                "sample_token": np.full(n, source.sample_tokens[source.image_sample[i]], dtype=object),
                "camera": np.full(n, source.cameras[i], dtype=object),
                "label": classes[det.labels],
                "score": det.scores,
                **{c: boxes[:, j] for j, c in enumerate(BOX2D_COLS)},
            }
        )
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return table_from_columns(
        cols,
        TableKind.BOXES2D,
        taxonomy=ck.taxonomy.name,
        provenance=(provenance,),
        samples=tuple(source.sample_tokens),
    )


def detect_images(
    ck: LoadedCheckpoint,
    source: CameraSource,
    *,
    device: str = "cpu",
    batch_size: int = 8,
    workers: int = 0,
    score_threshold: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Table | None:
    """Run a camera checkpoint over a source. Returns the table on rank 0 (None on other ranks)."""

    def assemble(merged: dict[int, Any], ck: LoadedCheckpoint, provenance: dict[str, Any]) -> Table:
        cfg = ck.config
        if ck.plugin.output_kind is TableKind.BOXES2D:
            return boxes2d_table(merged, source, ck, provenance)
        return boxes3d_table(merged, source, ck, cfg.max_boxes, cfg.bev_nms_iou, provenance)

    return detect_sharded(
        ck,
        source,
        run_camera_model,
        assemble,
        device=device,
        batch_size=batch_size,
        workers=workers,
        score_threshold=score_threshold,
        progress=progress,
        provenance={"image_wh": list(ck.config.image_wh)},
    )

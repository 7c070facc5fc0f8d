"""The detection engine of the camera detectors: a checkpoint and a camera source in, one table out.

FCOS3D (Boxes3D output): each image's camera-frame boxes go to the output frame with the camera
pose, then NMS within each class across the sample's cameras (their fields of view overlap, so an
object seen by two cameras keeps one box, tagged with the camera that gave it). CenterNet2-lite
(Boxes2D output): each image's boxes are scaled back to the original image's pixels. Every sample
of the split is declared. Under torchrun the images are sharded across ranks and rank 0 writes.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from lt3d.detectors.config import to_dict
from lt3d.detectors.data.image_dataset import ImageInferenceSet, collate_images
from lt3d.detectors.engine import distributed
from lt3d.detectors.engine.checkpoint import LoadedCheckpoint, build_model
from lt3d.detectors.engine.train import resolve_device
from lt3d.detectors.ops.bev_iou import nms_per_class
from lt3d.detectors.ops.camera_boxes import boxes_from_camera
from lt3d.detectors.types import ATTRIBUTES
from lt3d.tables.schema import BOX2D_COLS, TableKind
from lt3d.tables.table import Table, table_from_columns


def run_camera_model(model, source, indices: list[int], device: torch.device, batch_size: int, workers: int,
                     progress=None) -> dict:
    """Per image index: the model's detections (camera frame / input pixels)."""
    loader = torch.utils.data.DataLoader(ImageInferenceSet(source, indices), batch_size=batch_size,
                                         num_workers=workers, collate_fn=collate_images)
    out: dict = {}
    with torch.inference_mode():
        for batch in loader:
            batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
            raw = model(batch["image"])
            for i, det in zip(batch["index"].tolist(), model.detect(raw, batch)):
                out[i] = det
            if progress:
                progress(len(out), len(indices))
    return out


def boxes3d_table(dets: dict, source, ck: LoadedCheckpoint, score_threshold: float, max_boxes: int, nms_iou: float,
                  provenance: dict) -> Table:
    """Per-image camera-frame boxes -> one Boxes3D table in the output frame, cross-camera NMS per sample."""
    classes = np.asarray(ck.taxonomy.classes, dtype=object)
    attr_names = np.asarray([*ATTRIBUTES, None], dtype=object)
    parts = []
    for s in range(len(source.sample_tokens)):
        rows = []
        for i in np.flatnonzero(source.image_sample == s):
            det = dets[int(i)]
            keep = det.scores >= score_threshold
            if not keep.any():
                continue
            center, lwh, yaw, vel = boxes_from_camera(det.boxes[keep], source.poses[i])
            rows.append((center, lwh, yaw, vel, det.scores[keep], det.labels[keep],
                         det.attributes[keep] if det.attributes is not None else np.full(int(keep.sum()), -1),
                         np.full(int(keep.sum()), source.cameras[i], dtype=object)))
        if not rows:
            continue
        center, lwh, yaw, vel, score, label, attr, cam = (np.concatenate(x) for x in zip(*rows))
        kept = nms_per_class(np.column_stack([center[:, :2], lwh[:, :2], yaw]), score, label, nms_iou)[:max_boxes]
        parts.append({"sample_token": np.full(len(kept), source.sample_tokens[s], dtype=object),
                      "label": classes[label[kept]], "score": score[kept], "x": center[kept, 0], "y": center[kept, 1],
                      "z": center[kept, 2], "length": lwh[kept, 0], "width": lwh[kept, 1], "height": lwh[kept, 2],
                      "yaw": yaw[kept], "vx": vel[kept, 0], "vy": vel[kept, 1], "camera": cam[kept],
                      "attribute": attr_names[attr[kept]]})
    keys = ("sample_token", "label", "score", "x", "y", "z", "length", "width", "height", "yaw", "vx", "vy", "camera",
            "attribute")
    cols = {k: (np.concatenate([p[k] for p in parts]) if parts else
                np.zeros(0, dtype=object if k in ("sample_token", "label", "camera", "attribute") else np.float64))
            for k in keys}
    return table_from_columns(cols, TableKind.BOXES3D, frame=source.frame, taxonomy=ck.taxonomy.name,
                              provenance=(provenance,), samples=tuple(source.sample_tokens))


def boxes2d_table(dets: dict, source, ck: LoadedCheckpoint, score_threshold: float, provenance: dict) -> Table:
    """Per-image detections (input pixels) -> one Boxes2D table in each image's original pixels."""
    classes = np.asarray(ck.taxonomy.classes, dtype=object)
    parts = []
    for i in range(len(source)):
        det = dets[i]
        keep = det.scores >= score_threshold
        sx, sy = source.scale(i)
        boxes = det.boxes[keep].astype(np.float64) / np.array([sx, sy, sx, sy])
        w, h = source.size_wh[i]
        boxes = np.clip(boxes, 0, [w, h, w, h])
        parts.append({"sample_token": np.full(int(keep.sum()), source.sample_tokens[source.image_sample[i]], dtype=object),
                      "camera": np.full(int(keep.sum()), source.cameras[i], dtype=object),
                      "label": classes[det.labels[keep]], "score": det.scores[keep],
                      **{c: boxes[:, j] for j, c in enumerate(BOX2D_COLS)}})
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return table_from_columns(cols, TableKind.BOXES2D, taxonomy=ck.taxonomy.name, provenance=(provenance,),
                              samples=tuple(source.sample_tokens))


def detect_images(ck: LoadedCheckpoint, source, *, device: str = "cpu", batch_size: int = 8, workers: int = 0,
                  score_threshold: float | None = None, progress=None) -> Table | None:
    """Run a camera checkpoint over a source. Returns the table on rank 0 (None on other ranks)."""
    dev = resolve_device(device)
    ctx = distributed.setup(device)
    if score_threshold is not None:  # the model drops candidates below its config's threshold
        ck = replace(ck, config=replace(ck.config, score_threshold=score_threshold))
    model = build_model(ck).to(dev)
    cfg = ck.config
    threshold = cfg.score_threshold
    indices = list(range(len(source)))[ctx.rank::ctx.world_size]
    dets = run_camera_model(model, source, indices, dev, batch_size, workers, progress if ctx.is_main else None)
    gathered = distributed.gather_objects(ctx, dets)
    table = None
    if ctx.is_main:
        merged = {k: v for part in gathered for k, v in part.items()}
        provenance = {"tool": "detect", "detector": ck.payload["detector"], "checkpoint": str(ck.path),
                      "checkpoint_sha256": ck.sha256, "preset": ck.payload.get("preset"), "config": to_dict(cfg),
                      "score_threshold": threshold, "image_wh": list(cfg.image_wh)}
        if ck.plugin.output_kind is TableKind.BOXES2D:
            table = boxes2d_table(merged, source, ck, threshold, provenance)
        else:
            table = boxes3d_table(merged, source, ck, threshold, cfg.max_boxes, cfg.bev_nms_iou, provenance)
    distributed.shutdown(ctx)
    return table

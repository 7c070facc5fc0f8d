"""The detection engine: a checkpoint and a LiDAR source in, one Boxes3D table out.

Boxes come out in the source's output frame (global for nuScenes-format data, ego for AV2) with
fine-class labels of the checkpoint's taxonomy, at most ``max_boxes`` per sample, and every sample
of the split declared (also those with no box). Under torchrun the samples are sharded across
ranks and rank 0 assembles the one table in split order.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from lt3d.data.mmdet3d_infos import lidar_boxes_to_global
from lt3d.detectors.config import to_dict
from lt3d.detectors.contract import LoadedCheckpoint
from lt3d.detectors.data.dataset import InferenceSet, collate
from lt3d.detectors.engine import distributed
from lt3d.detectors.engine.checkpoint import build_model
from lt3d.detectors.engine.device import resolve_device
from lt3d.detectors.ops.attributes import speed_attributes
from lt3d.detectors.types import Detections
from lt3d.parallel import quiet_loader_worker_signals
from lt3d.tables.provenance import training_record
from lt3d.tables.schema import TableKind
from lt3d.tables.table import Table, table_from_columns

if TYPE_CHECKING:
    from lt3d.detectors.data.sources import LidarSource


def run_model(
    model: Any,
    source: LidarSource,
    indices: list[int],
    device: torch.device,
    batch_size: int,
    workers: int,
    progress: Callable[[int, int], None] | None = None,
) -> dict[int, Detections]:
    """Detections (sensor frame) for the given sample indices of ``source``."""
    loader = torch.utils.data.DataLoader(
        InferenceSet(source, model.grid, indices),
        batch_size=batch_size,
        worker_init_fn=quiet_loader_worker_signals,
        num_workers=workers,
        collate_fn=collate,
    )
    out: dict[int, Detections] = {}
    with torch.inference_mode():
        for batch in loader:
            raw = model(batch["points"].to(device), batch["batch_index"].to(device), batch["batch_size"])
            for i, det in zip(batch["index"].tolist(), model.detect(raw)):
                out[i] = det
            if progress:
                progress(len(out), len(indices))
    return out


def detections_table(
    dets: dict[int, Detections], source: LidarSource, ck: LoadedCheckpoint, max_boxes: int, provenance: dict[str, Any]
) -> Table:
    """Assemble per-sample detections into a Boxes3D table in the source's frame, with each box's
    nuScenes attribute named from its class and predicted speed (``ops.attributes``).
    """
    cols: dict[str, list[Any]] = {
        k: [] for k in ("sample_token", "label", "score", "x", "y", "z", "length", "width", "height", "yaw", "vx", "vy")
    }
    classes = np.asarray(ck.taxonomy.classes, dtype=object)
    for i, token in enumerate(source.sample_tokens):
        det = dets[i]
        keep = np.argsort(-det.scores, kind="stable")[:max_boxes]  # the model applied the score threshold
        if not len(keep):
            continue
        boxes = det.boxes[keep].astype(np.float64)
        frame_cols = lidar_boxes_to_global(boxes[:, :7], boxes[:, 7:9], source.sensor_to_output(i))
        for key, values in frame_cols.items():
            cols[key].append(np.asarray(values))
        cols["sample_token"].append(np.full(len(keep), token, dtype=object))
        cols["label"].append(classes[det.labels[keep]])
        cols["score"].append(det.scores[keep])
    arrays = {
        k: (np.concatenate(v) if v else np.zeros(0, dtype=object if k in ("sample_token", "label") else np.float64))
        for k, v in cols.items()
    }
    attributes = speed_attributes(arrays["label"], arrays["vx"], arrays["vy"], ck.taxonomy.name)
    if attributes is not None:
        arrays["attribute"] = attributes
    return table_from_columns(
        arrays,
        TableKind.BOXES3D,
        frame=source.frame,
        taxonomy=ck.taxonomy.name,
        provenance=(provenance,),
        samples=tuple(source.sample_tokens),
    )


def detect_sharded(
    ck: LoadedCheckpoint,
    source: Any,
    run: Callable[..., dict[int, Any]],
    assemble: Callable[[dict[int, Any], LoadedCheckpoint, dict[str, Any]], Table],
    *,
    device: str,
    batch_size: int,
    workers: int,
    score_threshold: float | None,
    progress: Callable[[int, int], None] | None,
    provenance: dict[str, Any],
) -> Table | None:
    """The detection flow both engines share: apply ``score_threshold`` to the model's config (the
    model drops candidates below it), shard the source's items across torchrun ranks, run
    ``run(model, source, indices, device, batch_size, workers, progress) -> {index: detections}``,
    gather on rank 0 and ``assemble(merged, ck, provenance) -> Table`` there (None on other ranks).
    """
    dev = resolve_device(device)
    ctx = distributed.setup(device)
    if score_threshold is not None:
        ck = replace(ck, config=replace(ck.config, score_threshold=score_threshold))
    model = build_model(ck).to(dev)
    indices = list(range(len(source)))[ctx.rank :: ctx.world_size]
    dets = run(model, source, indices, dev, batch_size, workers, progress if ctx.is_main else None)
    gathered = distributed.gather_objects(ctx, dets)
    table = None
    if ctx.is_main and gathered is not None:  # rank 0 holds every rank's part
        merged = {k: v for part in gathered for k, v in part.items()}
        provenance = {
            "tool": "detect",
            "detector": ck.payload["detector"],
            "modality": ck.plugin.modality,
            "checkpoint": str(ck.path),
            "checkpoint_sha256": ck.sha256,
            "preset": ck.payload.get("preset"),
            "config": to_dict(ck.config),
            "score_threshold": ck.config.score_threshold,
            # What the evaluator's training-overlap guard reads (lt3d.tables.provenance).
            "training": training_record(
                ck.payload["detector"], str(ck.path), ck.sha256, ck.payload.get("train_samples")
            ),
            **provenance,
        }
        table = assemble(merged, ck, provenance)
    distributed.shutdown(ctx)
    return table


def detect(
    ck: LoadedCheckpoint,
    source: LidarSource,
    *,
    device: str = "cpu",
    batch_size: int = 4,
    workers: int = 0,
    score_threshold: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Table | None:
    """Run a LiDAR checkpoint over a source. Returns the table on rank 0 (None on other ranks)."""

    def assemble(merged: dict[int, Any], ck: LoadedCheckpoint, provenance: dict[str, Any]) -> Table:
        return detections_table(merged, source, ck, ck.config.max_boxes, provenance)

    return detect_sharded(
        ck,
        source,
        run_model,
        assemble,
        device=device,
        batch_size=batch_size,
        workers=workers,
        score_threshold=score_threshold,
        progress=progress,
        provenance={"sweeps": source.sweeps_used},
    )

"""Projection + IoU rescoring (protocol §6).

Each LiDAR box is projected into every camera of its sample (near-plane clipping, image clipping,
axis-aligned 2D box) and compared with that camera's 2D detections: IoU >= ``iou_threshold`` with a
same-class detection (any class when class-agnostic) in some camera -> score x ``up_factor``;
visible in some camera but matched in none -> x ``down_factor``; visible in no camera -> unchanged
(a box whose sample has no camera rows at all is counted apart, as ``no_camera``, and warned about).

Evidence: the 2D detections (``Evidence.boxes2d``) when given, else the RGB 3D detections
projected into the cameras; given both, the 2D boxes are used and the RGB table is not. The
provenance entry records which (``evidence_used``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lt3d.cameras.projection import BOX_EDGES, DEFAULT_NEAR_M, rescore_kernel
from lt3d.cameras.rig import CameraRig, box_arrays, camera_boxes_to_2d, check_frames_by_geometry, detections_per_camera
from lt3d.errors import LT3DError
from lt3d.fusion.stage import (
    ComposableStage,
    Evidence,
    StageResult,
    StageSummary,
    check_boxes2d_in_images,
    check_evidence_covers,
    check_lidar,
    check_same_frame,
    class_counts,
    digest_unless,
    no_camera_mask,
    slug_text,
)
from lt3d.parallel import map_row_chunks
from lt3d.tables.table import Table, column_codes, unique_strings


@dataclass(frozen=True, repr=False)
class Rescore(ComposableStage):
    """Rescoring stage.

    Attributes:
        iou_threshold: IoU needed between the projected box and a 2D detection.
        up_factor: score multiplier for a match.
        down_factor: score multiplier for visible-but-unmatched boxes.
        class_agnostic: match 2D detections of any class.
        clip_scores: clip the new scores to [0, 1].
        near_m: near clipping plane, metres in front of the camera.
        min_2d_score: 2D detections scoring below this are ignored.
    """

    iou_threshold: float = 0.5
    up_factor: float = 1.25
    down_factor: float = 0.75
    class_agnostic: bool = False
    clip_scores: bool = False
    near_m: float = DEFAULT_NEAR_M
    min_2d_score: float = 0.0
    name: str = "rescore"

    def __post_init__(self) -> None:
        if not 0 < self.iou_threshold <= 1:
            raise LT3DError(f"rescore: iou_threshold must be in (0, 1], got {self.iou_threshold}")
        values = (self.up_factor, self.down_factor, self.near_m, self.min_2d_score)
        if not all(np.isfinite(values)) or self.up_factor < 0 or self.down_factor < 0 or self.near_m <= 0:
            raise LT3DError("rescore: factors must be finite and >= 0, near_m > 0 and min_2d_score a number")

    def needs(self) -> tuple[tuple[str, ...], ...]:
        return (("cameras",), ("boxes2d", "rgb"))  # 2D boxes, or 3D camera detections projected

    def output_slug(self) -> str:
        default = Rescore(iou_threshold=self.iou_threshold)
        return f"rescore-iou{slug_text(float(self.iou_threshold))}" + digest_unless(self, default)

    def evidence_2d(self, evidence: Evidence, rig: CameraRig) -> Table:
        if evidence.boxes2d is not None:
            boxes2d = evidence.boxes2d
        else:
            boxes2d = camera_boxes_to_2d(evidence.table("rgb"), rig, self.near_m)
        if self.min_2d_score > 0:
            boxes2d = boxes2d.filter(boxes2d.col("score").astype(np.float64) >= self.min_2d_score)
        return boxes2d

    def match_status(self, lidar: Table, evidence: Evidence) -> np.ndarray:
        """(N,) int8 status per LiDAR box: 1 match, 0 visible but unmatched, -1 visible in no camera."""
        cameras = evidence.table("cameras")
        rig = CameraRig.from_table(cameras)
        check_frames_by_geometry(self.name, lidar, cameras, rig)
        boxes2d = self.evidence_2d(evidence, rig)
        labels = sorted(set(unique_strings(lidar, "label")) | set(unique_strings(boxes2d, "label")))
        det_offsets, det_boxes, _ = detections_per_camera(boxes2d, rig, labels)
        center, lwh, quat = box_arrays(lidar)
        sample = column_codes(lidar, "sample_token", rig.samples)
        label = column_codes(lidar, "label", labels)

        def status_of_rows(lo: int, hi: int) -> np.ndarray:
            status: np.ndarray = rescore_kernel(
                center[lo:hi],
                lwh[lo:hi],
                quat[lo:hi],
                label[lo:hi],
                sample[lo:hi],
                rig.offsets,
                rig.rot,
                rig.trans,
                rig.intr,
                rig.wh,
                det_offsets,
                det_boxes,
                len(labels),
                self.class_agnostic,
                self.iou_threshold,
                self.near_m,
                BOX_EDGES,
            )
            return status

        # Each box's status is its own: row ranges run in parallel threads (the kernel drops the GIL).
        return np.concatenate(map_row_chunks(status_of_rows, len(lidar)))

    def __call__(self, lidar: Table, evidence: Evidence) -> StageResult:
        check_lidar(lidar, self.name)
        self.check_evidence(evidence)
        check_same_frame(self.name, lidar, "LiDAR", evidence.cameras, "cameras")
        check_same_frame(self.name, evidence.rgb, "RGB", evidence.cameras, "cameras")
        check_evidence_covers(self.name, lidar, evidence.cameras, "cameras")
        check_evidence_covers(
            self.name,
            lidar,
            evidence.boxes2d if evidence.boxes2d is not None else evidence.rgb,
            "2D boxes" if evidence.boxes2d is not None else "RGB detections",
        )
        check_boxes2d_in_images(self.name, evidence.boxes2d, evidence.cameras)
        no_camera = no_camera_mask(self.name, lidar, evidence.cameras)
        status = self.match_status(lidar, evidence)
        factor = np.where(status == 1, self.up_factor, np.where(status == 0, self.down_factor, 1.0))
        scores = lidar.col("score").astype(np.float64) * factor
        if self.clip_scores:
            scores = np.clip(scores, 0.0, 1.0)
        out = lidar.with_column("score", scores)
        counts = {"up": status == 1, "down": status == 0, "unchanged": (status == -1) & ~no_camera}
        if no_camera.any():  # counted apart: boxes no camera could ever see, not boxes rescoring left alone
            counts["no_camera"] = no_camera
        summary = StageSummary(self.name, class_counts(lidar, counts))
        used = "boxes2d" if evidence.boxes2d is not None else "rgb projected into the cameras"
        return StageResult(self.stamp(out, evidence.boxes2d, evidence.rgb, evidence_used=used), (summary,))

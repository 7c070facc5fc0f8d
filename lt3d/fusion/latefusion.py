"""Calibrated late fusion in the image plane (the LT3D late-fusion follow-up, reference notes §9).

Per sample, with the LiDAR Boxes3D, a Boxes2D table and the Cameras table:

1. LiDAR boxes scoring <= ``min_lidar_score`` are dropped from the output; 2D boxes scoring below
   ``min_2d_score`` are ignored.
2. Per camera, every LiDAR box is projected with the rescore stage's projection (near-plane
   clipping, clipped to the image; ``project_into_sample_cameras_kernel``). Class-agnostic IoU
   with that camera's 2D boxes; pairs with IoU > ``iou_threshold`` are candidates; the one-to-one
   assignment maximises the sum of (IoU - threshold) over matched pairs (what the follow-up's
   cost-limited Jonker-Volgenant call computes; ``scipy.optimize.linear_sum_assignment`` here).
3. A matched pair (LiDAR score s3, class n3; 2D score s2, class n2): same class -> the Bayesian
   rule of :func:`lt3d.fusion.calibration.bayes_fuse` with a = calibrated 2D probability
   (``c[n2] * s2``, or Platt), b = calibrated 3D probability (s3, or Platt), prior p[n2].
   Different classes -> by ``relabel``: ``always`` (the follow-up: class n2, score s2),
   ``same-superclass`` (that, only when n2 and n3 share a coarse class; otherwise matched with
   n3's score unchanged), ``never`` (matched, n3's score unchanged).
4. A box matched in several cameras keeps its highest fused score (and that match's label); a box
   visible in some camera but matched in none: score x ``unmatched_factor``; visible in none:
   unchanged.
5. Output: the kept rows in input order, same columns, ``label`` updated where relabelled, plus
   ``fusion_matched_camera`` (null if none) and ``fusion_source_label`` (the label before fusion).

Departures from the follow-up's code, on purpose: a and b are clipped to [0, 1 - 1e-6] (its a
can exceed 1, which makes the rule return values outside [0, 1]); the projection is ours
(near plane at ``near_m`` with edge clipping instead of dropping corners closer than 0.5 m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
from scipy.optimize import linear_sum_assignment

from lt3d.errors import LT3DError
from lt3d.fusion.calibration import Calibration, bayes_fuse, calibrated, load_latefusion_presets
from lt3d.cameras.rig import (CameraRig, box_arrays, camera_rows, check_frames_by_geometry,
                                 project_into_sample_cameras)
from lt3d.cameras.projection import DEFAULT_NEAR_M
from lt3d.fusion.stage import (ComposableStage, Evidence, StageResult, StageSummary, check_boxes2d_in_images,
                               check_evidence_covers, check_lidar, check_same_frame, class_counts, no_camera_mask)
from lt3d.tables.table import Table, column_codes, unique_strings
from lt3d.taxonomy import load_taxonomy

RELABEL_MODES = ("always", "same-superclass", "never")


def assign_pairs(iou: np.ndarray, iou_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one assignment of rows to columns maximising sum(IoU - threshold) over the pairs
    with IoU > threshold. Returns (rows, cols) of the matched pairs."""
    valid = iou > iou_threshold
    if not valid.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rows_any, cols_any = np.flatnonzero(valid.any(1)), np.flatnonzero(valid.any(0))
    sub = iou[np.ix_(rows_any, cols_any)]
    gain = np.where(sub > iou_threshold, sub - iou_threshold, 0.0)
    r, c = linear_sum_assignment(gain, maximize=True)
    ok = sub[r, c] > iou_threshold
    return rows_any[r[ok]], cols_any[c[ok]]


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,4) x (M,4) axis-aligned boxes (x1, y1, x2, y2) -> (N,M) IoU."""
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


@dataclass(frozen=True)
class Matches:
    """Image-plane matches of one LiDAR table (independent of the calibration).

    Attributes:
        kept: (N,) rows of the LiDAR table kept (score > ``min_lidar_score``).
        visible: (N,) kept rows that project into some camera.
        box: (M,) LiDAR row of each matched pair.
        camera: (M,) camera name index (into ``camera_names``) of each pair.
        camera_order: (M,) rig row of each pair (the order cameras are visited).
        score_2d: (M,) the 2D score; label_2d: (M,) its class code into ``classes``.
        classes: class names the codes index; camera_names: camera names.
        no_camera: (N,) rows whose sample has no camera rows at all (counted apart from unseen).
    """

    kept: np.ndarray
    visible: np.ndarray
    box: np.ndarray
    camera: np.ndarray
    camera_order: np.ndarray
    score_2d: np.ndarray
    label_2d: np.ndarray
    classes: list[str]
    camera_names: list[str]
    no_camera: np.ndarray | None = None


@dataclass(frozen=True, repr=False)
class LateFusion(ComposableStage):
    """Late-fusion stage (module docstring).

    Attributes:
        calibration: per-class calibration; None means the ``lt3d-lf`` preset's published values.
        iou_threshold: IoU a (projected LiDAR box, 2D box) pair must exceed.
        min_lidar_score: LiDAR boxes scoring at or below this are dropped.
        min_2d_score: 2D boxes scoring below this are ignored.
        relabel: "always", "same-superclass" or "never".
        unmatched_factor: score multiplier for boxes visible in some camera and matched in none.
        near_m: near clipping plane of the projection, metres.
        allow_calibration_overlap: fuse even samples the calibration was fitted on.
    """

    calibration: Calibration | None = field(default=None, compare=False)
    iou_threshold: float = 0.5
    min_lidar_score: float = 0.1
    min_2d_score: float = 0.2
    relabel: str = "always"
    unmatched_factor: float = 0.3
    near_m: float = DEFAULT_NEAR_M
    allow_calibration_overlap: bool = False
    name: str = "latefusion"

    def __post_init__(self) -> None:
        if self.relabel not in RELABEL_MODES:
            raise LT3DError(f"latefusion: relabel must be one of {', '.join(RELABEL_MODES)}, got '{self.relabel}'")
        checks = {"iou_threshold": 0 <= self.iou_threshold < 1,
                  "min_lidar_score": np.isfinite(self.min_lidar_score) and 0 <= self.min_lidar_score < 1,
                  "min_2d_score": np.isfinite(self.min_2d_score) and 0 <= self.min_2d_score < 1,
                  "unmatched_factor": np.isfinite(self.unmatched_factor) and self.unmatched_factor >= 0,
                  "near_m": self.near_m > 0}
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise LT3DError(f"latefusion: invalid {', '.join(f'{k}={getattr(self, k)}' for k in bad)} "
                            "(iou and the score thresholds in [0, 1), unmatched_factor >= 0, near_m > 0)")

    @classmethod
    def from_preset(cls, name: str, **overrides) -> LateFusion:
        """The preset's calibration and thresholds (``lt3d-lf``: the follow-up's), then ``overrides``."""
        presets = load_latefusion_presets()
        if name not in presets:
            raise LT3DError(f"unknown late-fusion preset '{name}'; choose one of {', '.join(presets)}")
        params = {**presets[name]["stage"], "calibration": Calibration.from_preset(name), **overrides}
        return cls(**params)

    @property
    def active_calibration(self) -> Calibration:
        return self.calibration if self.calibration is not None else Calibration.from_preset("lt3d-lf")

    def parameters(self) -> dict:
        params = {k: getattr(self, k) for k in ("iou_threshold", "min_lidar_score", "min_2d_score", "relabel",
                                                 "unmatched_factor", "near_m", "allow_calibration_overlap")}
        params["calibration"] = self.active_calibration.summary()
        return params

    # --- checks -----------------------------------------------------------------------------

    def check_evidence(self, evidence: Evidence) -> None:
        evidence.require(self.name, boxes2d=True, cameras=True)

    def check_inputs(self, lidar: Table, evidence: Evidence) -> None:
        check_lidar(lidar, self.name)
        evidence.require(self.name, boxes2d=True, cameras=True)
        cal = self.active_calibration
        for table, what in ((lidar, "LiDAR table"), (evidence.boxes2d, "2D table")):
            if table.taxonomy is not None and table.taxonomy != cal.taxonomy:
                raise LT3DError(f"latefusion: the {what} is in taxonomy '{table.taxonomy}' but the calibration "
                                f"({cal.source or cal.method}) is for '{cal.taxonomy}'")
        check_same_frame(self.name, lidar, "LiDAR", evidence.cameras, "cameras")
        check_evidence_covers(self.name, lidar, evidence.cameras, "cameras")
        check_evidence_covers(self.name, lidar, evidence.boxes2d, "2D boxes")
        check_boxes2d_in_images(self.name, evidence.boxes2d, evidence.cameras)
        tax = load_taxonomy(cal.taxonomy)
        for table, what in ((lidar, "LiDAR boxes"), (evidence.boxes2d, "2D boxes")):
            unknown = sorted(set(unique_strings(table, "label")) - set(tax.classes))
            if unknown:
                raise LT3DError(f"latefusion: {what} have labels not in taxonomy '{cal.taxonomy}': {', '.join(unknown)}")
        cal.require_classes(unique_strings(evidence.boxes2d, "label"), "2D boxes")
        cal.require_classes(unique_strings(lidar, "label"), "LiDAR boxes")
        if cal.samples and not self.allow_calibration_overlap:
            overlap = set(lidar.sample_list()) & set(cal.samples)
            if overlap:
                raise LT3DError(f"latefusion: {len(overlap)} sample(s) of the LiDAR table were used to fit the "
                                f"calibration ({cal.source or cal.method}); fusing them would tune on the evaluated "
                                "split (pass allow_calibration_overlap=True to do it anyway)")

    # --- matching (calibration-free) and fusion ---------------------------------------------

    def match(self, lidar: Table, evidence: Evidence) -> Matches:
        """Project, compute IoU per camera and assign one-to-one (no scores are fused here)."""
        rig = CameraRig.from_table(evidence.cameras)
        check_frames_by_geometry(self.name, lidar, evidence.cameras, rig)
        cal = self.active_calibration
        classes = list(load_taxonomy(cal.taxonomy).classes)
        kept = lidar.col("score").astype(np.float64) > self.min_lidar_score
        rows = np.flatnonzero(kept)
        center, lwh, quat = box_arrays(lidar)
        sample = np.full(len(lidar), -1, np.int64)
        sample[rows] = column_codes(lidar.take(rows), "sample_token", rig.samples)
        box_index, cam_row, proj, _, _ = project_into_sample_cameras(center, lwh, quat, sample, rig, self.near_m)
        visible = np.zeros(len(lidar), bool)
        visible[box_index] = True
        b2 = evidence.boxes2d
        b2 = b2.filter(b2.col("score").astype(np.float64) >= self.min_2d_score)
        det_cam = camera_rows(b2, rig)
        det_box = np.stack([b2.col(c).astype(np.float64) for c in ("x1", "y1", "x2", "y2")], 1).reshape(-1, 4)
        det_score = b2.col("score").astype(np.float64)
        det_label = column_codes(b2, "label", classes)
        det_order = np.argsort(det_cam, kind="stable")
        det_cam_sorted = det_cam[det_order]
        pair_order = np.argsort(cam_row, kind="stable")
        cams_with_pairs, pair_start = np.unique(cam_row[pair_order], return_index=True)
        pair_end = np.r_[pair_start[1:], len(pair_order)]
        out_box, out_cam, out_det = [], [], []
        for k, lo, hi in zip(cams_with_pairs, pair_start, pair_end):
            d_lo, d_hi = np.searchsorted(det_cam_sorted, [k, k + 1])
            if d_hi == d_lo:
                continue
            pairs = pair_order[lo:hi]
            dets = det_order[d_lo:d_hi]
            r, c = assign_pairs(iou_matrix(proj[pairs], det_box[dets]), self.iou_threshold)
            out_box.append(box_index[pairs[r]])
            out_cam.append(np.full(len(r), k, np.int64))
            out_det.append(dets[c])
        cat = lambda parts, dtype: np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)  # noqa: E731
        box, cam, det = cat(out_box, np.int64), cat(out_cam, np.int64), cat(out_det, np.int64)
        camera_names = sorted(set(rig.cameras))
        name_code = {n: i for i, n in enumerate(camera_names)}
        cam_name = np.array([name_code[rig.cameras[k]] for k in cam], np.int64)
        return Matches(kept=kept, visible=visible & kept, box=box, camera=cam_name, camera_order=cam,
                       score_2d=det_score[det], label_2d=det_label[det], classes=classes, camera_names=camera_names,
                       no_camera=no_camera_mask(self.name, lidar, evidence.cameras))

    def fuse(self, lidar: Table, matches: Matches, calibration: Calibration | None = None,
             evidence_tables: tuple = ()) -> StageResult:
        """Apply a calibration to precomputed matches (the calibration search calls this often)."""
        cal = calibration or self.active_calibration
        classes = matches.classes
        arr = cal.arrays(classes)
        tax = load_taxonomy(cal.taxonomy)
        parent = np.array([tax.coarse_classes.index(tax.parent[c]) for c in classes])
        n = len(lidar)
        s3 = lidar.col("score").astype(np.float64)
        n3_all = column_codes(lidar, "label", classes)
        box = matches.box
        n3, n2, s2 = n3_all[box], matches.label_2d, matches.score_2d
        same = n3 == n2
        a = calibrated(s2, n2, arr["c"], arr["platt_2d"])
        b = calibrated(s3[box], n3, None, arr["platt_3d"])
        fused_same = bayes_fuse(a, b, arr["p"][n2])
        if self.relabel == "always":
            take_2d = ~same
        elif self.relabel == "same-superclass":
            take_2d = ~same & (parent[n2] == parent[n3])
        else:
            take_2d = np.zeros(len(box), bool)
        pair_score = np.where(same, fused_same, np.where(take_2d, s2, s3[box]))
        pair_label = np.where(same | take_2d, n2, n3)
        # Highest fused score per box; ties keep the first camera visited.
        order = np.lexsort((matches.camera_order, -pair_score, box))
        first = np.r_[True, box[order][1:] != box[order][:-1]] if len(order) else np.zeros(0, bool)
        best = order[first]
        matched = np.zeros(n, bool)
        matched[box[best]] = True
        score = np.where(matches.visible & ~matched, s3 * self.unmatched_factor, s3)
        score[box[best]] = pair_score[best]
        label = n3_all.copy()
        label[box[best]] = pair_label[best]
        relabelled = matched & (label != n3_all)
        camera = np.full(n, None, dtype=object)
        camera[box[best]] = np.array(matches.camera_names, dtype=object)[matches.camera[best]]
        bayes = np.zeros(n, bool)
        bayes[box[best]] = same[best]
        keep = matches.kept
        no_camera = matches.no_camera if matches.no_camera is not None else np.zeros(n, bool)
        source = lidar.col("label")
        out = lidar.with_column("score", score).with_column("label", np.array(classes, dtype=object)[label])
        out = out.with_column("fusion_matched_camera", pa.array(camera.tolist(), pa.string()))
        out = out.with_column("fusion_source_label", pa.array(source.tolist(), pa.string())).filter(keep)
        counts = {"fused": keep & bayes, "relabelled": keep & relabelled,
                  "matched_unchanged": keep & matched & ~bayes & ~relabelled,
                  "down_weighted": keep & matches.visible & ~matched, "unseen": keep & ~matches.visible & ~no_camera}
        if no_camera.any():  # counted apart from unseen: no camera rows at all for their samples
            counts["no_camera"] = keep & no_camera
        counts["dropped"] = ~keep
        summary = StageSummary(self.name, class_counts(lidar, counts))
        return StageResult(self.stamp(out, *evidence_tables), (summary,))

    def __call__(self, lidar: Table, evidence: Evidence) -> StageResult:
        self.check_inputs(lidar, evidence)
        return self.fuse(lidar, self.match(lidar, evidence), evidence_tables=(evidence.boxes2d, evidence.rgb))

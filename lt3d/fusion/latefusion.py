"""Calibrated late fusion in the image plane (the LT3D late-fusion follow-up, reference notes §9).

Per sample, with the LiDAR Boxes3D, a Boxes2D table and the Cameras table:

1. LiDAR candidates: a box scoring above its class's threshold (``min_lidar_score_per_class``,
   else ``min_lidar_score``), or a *rescue* candidate (its class in ``rescue_classes``, scoring
   above ``rescue_min_score``). Every other box leaves the output. 2D boxes scoring below
   ``min_2d_score`` are ignored.
2. Per camera, every candidate is projected with the rescore stage's projection (near-plane
   clipping, clipped to the image; ``project_into_sample_cameras_kernel``) and scored against that
   camera's 2D boxes by ``match_mode``:

   - ``iou`` (the follow-up): class-agnostic; pairs with IoU > ``iou_threshold``, gain IoU - threshold.
   - ``class_iou``: as ``iou``, compatible classes only.
   - ``class_relaxed`` (the IJCV release): compatible classes (the same label, or a (LiDAR label,
     2D label) pair of ``compatible_labels``) with IoU >= ``relaxed_iou``, or IoA (overlap / 2D
     box area) >= ``min_ioa_2d``, or the 2D box's centre inside the projected box (bounds
     inclusive; off when ``centre_inside_score`` is None). Match score S = max(IoU, IoA,
     ``centre_inside_score`` if the centre is inside); gain S - 1e-6.

   The one-to-one assignment maximises the sum of the gains over matched pairs (what the
   releases' cost-limited Jonker-Volgenant call computes; ``scipy.optimize.linear_sum_assignment``
   here; among tied optima either may be taken).
3. A matched pair (LiDAR score s3, class n3; 2D score s2, class n2): same class -> the Bayesian
   rule of :func:`lt3d.fusion.calibration.bayes_fuse` with a = calibrated 2D probability
   (``c[n2] * s2``, or Platt), b = calibrated 3D probability (s3, or Platt), prior p[n2].
   Different classes -> by ``relabel``: ``always`` (the follow-up: class n2, score s2),
   ``same-superclass`` (that, only when n2 and n3 share a coarse class; otherwise matched with
   n3's score unchanged), ``never`` (matched, n3's score unchanged).
4. A box matched in several cameras keeps its highest fused score (and that match's label; ties
   keep the camera visited first: ``camera_order``, then the cameras table's order). A rescue
   candidate matched in none: score x ``rescue_unmatched_factor``; another box visible in some
   camera but matched in none: score x ``unmatched_factor``; visible in none: unchanged.
5. Output: the kept rows in input order, same columns, ``label`` updated where relabelled, plus
   ``fusion_matched_camera`` (null if none) and ``fusion_source_label`` (the label before fusion).

Departures from the follow-up's code, on purpose: a and b are clipped to [0, 1 - 1e-6] (its a
can exceed 1, which makes the rule return values outside [0, 1]); the projection is ours
(near plane at ``near_m`` with edge clipping instead of dropping corners closer than 0.5 m).

``clip_probabilities=False`` (the ``lt3d-lf-ijcv`` preset) keeps the release's unclipped rule, so
fused scores above 1 are written as the release writes them; where its denominator
ab/p + (1-a)(1-b)/(1-p) is <= 0 (a > 1 with a low LiDAR score) the release writes a negative or
infinite score, and this stage writes 0.0 instead (ranked last, as the release's negative values
rank) and counts the box as ``rule_overflow``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from scipy.optimize import linear_sum_assignment

from lt3d.cameras.projection import DEFAULT_NEAR_M
from lt3d.cameras.rig import (
    CameraRig,
    box_arrays,
    camera_rows,
    check_frames_by_geometry,
    corner_boxes,
    project_into_sample_cameras,
)
from lt3d.errors import LT3DError
from lt3d.fusion.calibration import Calibration, bayes_fuse, calibrated, load_latefusion_presets
from lt3d.fusion.latefusion_kernels import camera_gain_kernel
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
from lt3d.tables.table import Table, column_codes, unique_strings
from lt3d.taxonomy import load_taxonomy

RELABEL_MODES = ("always", "same-superclass", "never")
PROJECTIONS = ("clip", "corners")
MATCH_MODES = ("iou", "class_iou", "class_relaxed")
MIN_MATCH_SCORE = 1e-6  # the IJCV release's LAP cost limit is 1 - this


def assign_by_gain(gain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one assignment of rows to columns maximising the sum of ``gain`` over matched pairs;
    pairs with gain <= 0 are never matched. Returns (rows, cols) of the matched pairs.
    """
    valid = gain > 0
    rows_any, cols_any = np.flatnonzero(valid.any(1)), np.flatnonzero(valid.any(0))
    r, c = assign_compacted(np.where(valid, gain, 0.0)[np.ix_(rows_any, cols_any)])
    return rows_any[r], cols_any[c]


def assign_compacted(gain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``assign_by_gain`` of a matrix already compacted: no negative gains, and every row and
    column with a positive one (what ``camera_gain_kernel`` returns).
    """
    if not gain.size:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    r, c = linear_sum_assignment(gain, maximize=True)
    ok = gain[r, c] > 0
    return r[ok], c[ok]


@dataclass(frozen=True)
class Matches:
    """Image-plane matches of one LiDAR table (independent of the calibration).

    Attributes:
        kept: (N,) rows of the LiDAR table kept (candidates: above their class's threshold, or rescue).
        visible: (N,) kept rows that project into some camera.
        box: (M,) LiDAR row of each matched pair.
        camera: (M,) camera name index (into ``camera_names``) of each pair.
        camera_order: (M,) rank of each pair's camera in the visiting order (``camera_order``
            first, then the rig's rows): ties between cameras go to the lower rank.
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
    rescue: np.ndarray | None = None


@dataclass(frozen=True, repr=False)
class LateFusion(ComposableStage):
    """Late-fusion stage (module docstring).

    Attributes:
        calibration: per-class calibration; None means the ``lt3d-lf`` preset's published values.
        iou_threshold: IoU a (projected LiDAR box, 2D box) pair must exceed (``iou``, ``class_iou``).
        min_lidar_score: LiDAR boxes scoring at or below this are dropped (unless rescued).
        min_lidar_score_per_class: per-class thresholds overriding ``min_lidar_score``.
        min_2d_score: 2D boxes scoring below this are ignored.
        relabel: "always", "same-superclass" or "never".
        unmatched_factor: score multiplier for boxes visible in some camera and matched in none.
        near_m: near clipping plane of the projection, metres (``corners``: the depth a corner must exceed).
        projection: "clip" (the rescore stage's: edges clipped at the near plane, sub-pixel) or
            "corners" (the IJCV release's: the box of the corners deeper than ``near_m``, integer
            pixels; :func:`lt3d.cameras.rig.corner_boxes`).
        allow_calibration_overlap: fuse even samples the calibration was fitted on.
        match_mode: "iou", "class_iou" or "class_relaxed" (module docstring).
        relaxed_iou: ``class_relaxed``: IoU at or above which a compatible pair is valid.
        min_ioa_2d: ``class_relaxed``: overlap / 2D-box area at or above which it is valid.
        centre_inside_score: ``class_relaxed``: match score of a pair whose 2D box's centre lies in
            the projected box (which makes it valid); None: the centre test is off.
        compatible_labels: (LiDAR label, 2D label) pairs that also count as compatible in the
            class modes (the IJCV release: ("adult", "child")).
        rescue_classes: classes whose boxes below their threshold are kept as rescue candidates
            when scoring above ``rescue_min_score``.
        rescue_min_score: score a rescue candidate must exceed.
        rescue_unmatched_factor: score multiplier for rescue candidates matched in no camera.
        camera_order: cameras visited first, in this order (ties between cameras go to the first).
        clip_probabilities: clip the calibrated probabilities to [0, 1 - 1e-6] before the Bayesian
            rule (False: the release's unclipped rule; see the module docstring).
    """

    calibration: Calibration | None = field(default=None, compare=False)
    iou_threshold: float = 0.5
    min_lidar_score: float = 0.1
    min_2d_score: float = 0.2
    relabel: str = "always"
    unmatched_factor: float = 0.3
    near_m: float = DEFAULT_NEAR_M
    allow_calibration_overlap: bool = False
    min_lidar_score_per_class: dict[str, float] = field(default_factory=dict)
    match_mode: str = "iou"
    relaxed_iou: float = 0.3
    min_ioa_2d: float = 0.7
    centre_inside_score: float | None = 0.51
    compatible_labels: tuple[tuple[str, str], ...] = ()
    rescue_classes: tuple[str, ...] = ()
    rescue_min_score: float = 0.05
    rescue_unmatched_factor: float = 0.0
    camera_order: tuple[str, ...] = ()
    clip_probabilities: bool = True
    projection: str = "clip"
    name: str = "latefusion"

    def __post_init__(self) -> None:
        if self.relabel not in RELABEL_MODES:
            raise LT3DError(f"latefusion: relabel must be one of {', '.join(RELABEL_MODES)}, got '{self.relabel}'")
        if self.projection not in PROJECTIONS:
            raise LT3DError(f"latefusion: projection must be one of {', '.join(PROJECTIONS)}, got '{self.projection}'")
        if self.match_mode not in MATCH_MODES:
            raise LT3DError(f"latefusion: match_mode must be one of {', '.join(MATCH_MODES)}, got '{self.match_mode}'")
        if not isinstance(self.min_lidar_score_per_class, dict):
            raise LT3DError(
                "latefusion: min_lidar_score_per_class must be a dict class -> score, not a "
                f"{type(self.min_lidar_score_per_class).__name__}"
            )
        for key in ("rescue_classes", "camera_order"):
            value = getattr(self, key)
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise LT3DError(f"latefusion: {key} must be a list of names, got {value!r}")
            object.__setattr__(self, key, tuple(value))
        pairs = tuple(tuple(p) for p in self.compatible_labels)
        if any(len(p) != 2 or not all(isinstance(v, str) for v in p) for p in pairs):
            raise LT3DError(
                f"latefusion: compatible_labels must be (LiDAR label, 2D label) pairs, got {self.compatible_labels!r}"
            )
        object.__setattr__(self, "compatible_labels", pairs)

        def unit(x: object) -> bool:
            return isinstance(x, (int, float, np.integer, np.floating)) and bool(np.isfinite(x)) and bool(0 <= x < 1)

        def factor(x: object) -> bool:
            return isinstance(x, (int, float, np.integer, np.floating)) and bool(np.isfinite(x)) and bool(x >= 0)

        checks = {
            "iou_threshold": unit(self.iou_threshold),
            "min_lidar_score": unit(self.min_lidar_score),
            "min_2d_score": unit(self.min_2d_score),
            "unmatched_factor": factor(self.unmatched_factor),
            "near_m": self.near_m > 0,
            "relaxed_iou": unit(self.relaxed_iou) or self.relaxed_iou == 1,
            "min_ioa_2d": factor(self.min_ioa_2d),
            "rescue_min_score": unit(self.rescue_min_score),
            "rescue_unmatched_factor": factor(self.rescue_unmatched_factor),
            "centre_inside_score": self.centre_inside_score is None or factor(self.centre_inside_score),
        }
        checks.update({f"min_lidar_score_per_class['{k}']": unit(v) for k, v in self.min_lidar_score_per_class.items()})
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            values = {
                **{k: getattr(self, k, None) for k in checks},
                **{f"min_lidar_score_per_class['{k}']": v for k, v in self.min_lidar_score_per_class.items()},
            }
            raise LT3DError(
                f"latefusion: invalid {', '.join(f'{k}={values[k]}' for k in bad)} "
                "(IoU and the score thresholds in [0, 1), factors, IoA and the centre score >= 0, "
                "near_m > 0)"
            )
        classes = set(load_taxonomy(self.active_calibration.taxonomy).classes)
        named = {
            "min_lidar_score_per_class": list(self.min_lidar_score_per_class),
            "rescue_classes": self.rescue_classes,
            "compatible_labels": [c for p in self.compatible_labels for c in p],
        }
        for key, names in named.items():
            unknown = sorted(set(names) - classes)
            if unknown:
                raise LT3DError(
                    f"latefusion: {key} names class(es) not in taxonomy "
                    f"'{self.active_calibration.taxonomy}': {', '.join(unknown)}"
                )

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> LateFusion:
        """The preset's rule, calibration and thresholds (``lt3d-lf``: the follow-up's;
        ``lt3d-lf-ijcv``: the IJCV release's final rule), then ``overrides``. A calibration with
        fitted LiDAR thresholds (``Calibration.lidar_thresholds``) sets them unless
        ``min_lidar_score_per_class`` is overridden too.
        """
        presets = load_latefusion_presets()
        if name not in presets:
            raise LT3DError(f"unknown late-fusion preset '{name}'; choose one of {', '.join(presets)}")
        params = {**presets[name]["stage"], "calibration": Calibration.from_preset(name), **overrides}
        cal = params["calibration"]
        if cal is not None and cal.lidar_thresholds and "min_lidar_score_per_class" not in overrides:
            params["min_lidar_score_per_class"] = {
                **params.get("min_lidar_score_per_class", {}),
                **cal.lidar_thresholds,
            }
        return cls(**params)

    @classmethod
    def from_calibration(cls, calibration: Calibration, **overrides: Any) -> LateFusion:
        """The rule a calibration was fitted for (``calibration.rule``, a preset) with it."""
        return cls.from_preset(calibration.rule, calibration=calibration, **overrides)

    @property
    def active_calibration(self) -> Calibration:
        return self.calibration if self.calibration is not None else Calibration.from_preset("lt3d-lf")

    def parameters(self) -> dict[str, Any]:
        params = {
            k: getattr(self, k)
            for k in (
                "match_mode",
                "iou_threshold",
                "min_lidar_score",
                "min_2d_score",
                "relabel",
                "unmatched_factor",
                "near_m",
                "projection",
                "allow_calibration_overlap",
            )
        }
        if self.match_mode == "class_relaxed":
            params.update(
                relaxed_iou=self.relaxed_iou, min_ioa_2d=self.min_ioa_2d, centre_inside_score=self.centre_inside_score
            )
        if self.match_mode != "iou":
            params["compatible_labels"] = [list(p) for p in self.compatible_labels]
        if self.min_lidar_score_per_class:
            params["min_lidar_score_per_class"] = dict(self.min_lidar_score_per_class)
        if self.rescue_classes:
            params.update(
                rescue_classes=list(self.rescue_classes),
                rescue_min_score=self.rescue_min_score,
                rescue_unmatched_factor=self.rescue_unmatched_factor,
            )
        if self.camera_order:
            params["camera_order"] = list(self.camera_order)
        params["clip_probabilities"] = self.clip_probabilities
        params["calibration"] = self.active_calibration.summary()
        return params

    def candidates(self, lidar: Table, code: np.ndarray, classes: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """(N,) kept rows (above their class's threshold, or rescue candidates) and (N,) rescue rows;
        ``code``: each row's label code into ``classes`` (-1: none of them).
        """
        threshold = np.array([self.min_lidar_score_per_class.get(c, self.min_lidar_score) for c in classes] + [np.inf])
        score = lidar.col("score").astype(np.float64)
        base = score > threshold[code]  # code -1 (not a class) -> inf: never a candidate
        rescuable = np.isin(code, [classes.index(c) for c in self.rescue_classes])
        rescue = ~base & rescuable & (score > self.rescue_min_score)
        return base | rescue, rescue

    # --- checks -----------------------------------------------------------------------------

    def needs(self) -> tuple[tuple[str, ...], ...]:
        return (("boxes2d",), ("cameras",))

    def output_slug(self) -> str:
        cal = self.active_calibration
        name = cal.method.removeprefix("preset:") if cal.method.startswith("preset:") else Path(cal.source).stem
        # calibration is compare=False: the name above says it; the digest covers the thresholds.
        return f"latefusion-{slug_text(name)}" + digest_unless(self, LateFusion.from_preset("lt3d-lf"))

    def check_inputs(self, lidar: Table, evidence: Evidence) -> None:
        check_lidar(lidar, self.name)
        self.check_evidence(evidence)
        cal = self.active_calibration
        boxes2d, cameras = evidence.table("boxes2d"), evidence.table("cameras")
        for table, what in ((lidar, "LiDAR table"), (boxes2d, "2D table")):
            if table.taxonomy is not None and table.taxonomy != cal.taxonomy:
                raise LT3DError(
                    f"latefusion: the {what} is in taxonomy '{table.taxonomy}' but the calibration "
                    f"({cal.source or cal.method}) is for '{cal.taxonomy}'"
                )
        check_same_frame(self.name, lidar, "LiDAR", cameras, "cameras")
        check_evidence_covers(self.name, lidar, cameras, "cameras")
        check_evidence_covers(self.name, lidar, boxes2d, "2D boxes")
        check_boxes2d_in_images(self.name, boxes2d, cameras)
        tax = load_taxonomy(cal.taxonomy)
        for table, what in ((lidar, "LiDAR boxes"), (boxes2d, "2D boxes")):
            unknown = sorted(set(unique_strings(table, "label")) - set(tax.classes))
            if unknown:
                raise LT3DError(
                    f"latefusion: {what} have labels not in taxonomy '{cal.taxonomy}': {', '.join(unknown)}"
                )
        cal.require_classes(unique_strings(boxes2d, "label"), "2D boxes")
        cal.require_classes(unique_strings(lidar, "label"), "LiDAR boxes")
        if cal.samples and not self.allow_calibration_overlap:
            overlap = set(lidar.sample_list()) & set(cal.samples)
            if overlap:
                raise LT3DError(
                    f"latefusion: {len(overlap)} sample(s) of the LiDAR table were used to fit the "
                    f"calibration ({cal.source or cal.method}); fusing them would tune on the evaluated "
                    "split (pass `allow_calibration_overlap=True` to do it anyway)"
                )

    # --- matching (calibration-free) and fusion ---------------------------------------------

    def match(self, lidar: Table, evidence: Evidence) -> Matches:
        """Project, compute IoU per camera and assign one-to-one (no scores are fused here)."""
        cameras = evidence.table("cameras")
        rig = CameraRig.from_table(cameras)
        check_frames_by_geometry(self.name, lidar, cameras, rig)
        cal = self.active_calibration
        classes = list(load_taxonomy(cal.taxonomy).classes)
        box_label = column_codes(lidar, "label", classes)
        kept, rescue = self.candidates(lidar, box_label, classes)
        rows = np.flatnonzero(kept)
        center, lwh, quat = box_arrays(lidar)
        sample = np.full(len(lidar), -1, np.int64)
        sample[rows] = column_codes(lidar.take(rows), "sample_token", rig.samples)
        if self.projection == "clip":
            box_index, cam_row, proj, _, _ = project_into_sample_cameras(center, lwh, quat, sample, rig, self.near_m)
        else:  # the pairs the clipping projection sees (a superset), boxed from their deep corners
            box_index, cam_row, _, _, _ = project_into_sample_cameras(
                center, lwh, quat, sample, rig, min(self.near_m, DEFAULT_NEAR_M)
            )
            proj, has = corner_boxes(center, lwh, quat, box_index, cam_row, rig, self.near_m)
            box_index, cam_row, proj = box_index[has], cam_row[has], proj[has]
        visible = np.zeros(len(lidar), bool)
        visible[box_index] = True
        b2 = evidence.table("boxes2d")
        b2 = b2.filter(b2.col("score").astype(np.float64) >= self.min_2d_score)
        det_cam = camera_rows(b2, rig)
        det_box = np.stack([b2.col(c).astype(np.float64) for c in ("x1", "y1", "x2", "y2")], 1).reshape(-1, 4)
        det_score = b2.col("score").astype(np.float64)
        det_label = column_codes(b2, "label", classes)
        compatible = np.eye(len(classes), dtype=bool)
        for a, b in self.compatible_labels:
            compatible[classes.index(a), classes.index(b)] = True
        det_order = np.argsort(det_cam, kind="stable")
        det_cam_sorted = det_cam[det_order]
        pair_order = np.argsort(cam_row, kind="stable")
        cams_with_pairs, pair_start = np.unique(cam_row[pair_order], return_index=True)
        pair_end = np.r_[pair_start[1:], len(pair_order)]
        det_lo = np.searchsorted(det_cam_sorted, cams_with_pairs)
        det_hi = np.searchsorted(det_cam_sorted, cams_with_pairs + 1)
        # Each camera's pairs and 2D boxes contiguous, in the order the loop below reads them.
        proj_sorted, pair_label = np.ascontiguousarray(proj[pair_order]), box_label[box_index[pair_order]]
        det_sorted, det_label_sorted = np.ascontiguousarray(det_box[det_order]), det_label[det_order]
        mode = MATCH_MODES.index(self.match_mode)
        use_centre = self.centre_inside_score is not None
        centre_score = float(self.centre_inside_score or 0.0)
        out_box, out_cam, out_det = [], [], []
        for k, lo, hi, d_lo, d_hi in zip(cams_with_pairs, pair_start, pair_end, det_lo, det_hi):
            if d_hi == d_lo:
                continue
            sub, sub_rows, sub_cols = camera_gain_kernel(
                proj_sorted[lo:hi],
                det_sorted[d_lo:d_hi],
                pair_label[lo:hi],
                det_label_sorted[d_lo:d_hi],
                compatible,
                mode,
                self.iou_threshold,
                self.relaxed_iou,
                self.min_ioa_2d,
                use_centre,
                centre_score,
                MIN_MATCH_SCORE,
            )
            if not len(sub_rows):
                continue
            r, c = assign_compacted(sub)
            pairs = pair_order[lo + sub_rows[r]]
            out_box.append(box_index[pairs])
            out_cam.append(np.full(len(pairs), k, np.int64))
            out_det.append(det_order[d_lo + sub_cols[c]])
        box, cam, det = (
            np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)
            for parts in (out_box, out_cam, out_det)
        )
        camera_names = sorted(set(rig.cameras))
        name_code = {n: i for i, n in enumerate(camera_names)}
        cam_name = np.array([name_code[rig.cameras[int(k)]] for k in cam], np.int64)
        first = {n: i for i, n in enumerate(self.camera_order)}
        rank = np.array([first.get(n, len(first) + k) for k, n in enumerate(rig.cameras)], np.int64)
        return Matches(
            kept=kept,
            visible=visible & kept,
            box=box,
            camera=cam_name,
            camera_order=rank[cam] if len(cam) else cam,
            score_2d=det_score[det],
            label_2d=det_label[det],
            classes=classes,
            camera_names=camera_names,
            no_camera=no_camera_mask(self.name, lidar, cameras),
            rescue=rescue,
        )

    def fuse(
        self,
        lidar: Table,
        matches: Matches,
        calibration: Calibration | None = None,
        evidence_tables: tuple[Table | None, ...] = (),
    ) -> StageResult:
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
        a = calibrated(s2, n2, arr["c"], arr["platt_2d"], clip=self.clip_probabilities)
        b = calibrated(s3[box], n3, None, arr["platt_3d"], clip=self.clip_probabilities)
        with np.errstate(divide="ignore", invalid="ignore"):
            fused_same = bayes_fuse(a, b, arr["p"][n2])
        # Unclipped, a > 1 can make the rule's denominator <= 0 (a negative or infinite score in
        # the release): written as 0.0 and counted (module docstring).
        overflow_pair = same & ~(np.isfinite(fused_same) & (fused_same >= 0))
        fused_same = np.where(overflow_pair, 0.0, fused_same)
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
        rescue = matches.rescue if matches.rescue is not None else np.zeros(n, bool)
        score = np.where(matches.visible & ~matched, s3 * self.unmatched_factor, s3)
        score = np.where(rescue & ~matched, s3 * self.rescue_unmatched_factor, score)
        score[box[best]] = pair_score[best]
        label = n3_all.copy()
        label[box[best]] = pair_label[best]
        relabelled = matched & (label != n3_all)
        if (label < 0).any():
            raise LT3DError(f"{self.name}: LiDAR labels outside taxonomy '{cal.taxonomy}' (check_inputs refuses them)")
        camera = np.full(n, -1, np.int64)  # the matched camera's index, -1 (null) where none
        camera[box[best]] = matches.camera[best]
        bayes = np.zeros(n, bool)
        bayes[box[best]] = same[best]
        overflow = np.zeros(n, bool)
        overflow[box[best]] = overflow_pair[best]
        keep = matches.kept
        no_camera = matches.no_camera if matches.no_camera is not None else np.zeros(n, bool)
        # The new columns built in Arrow (the search calls this often: Python lists cost more than the rule).
        source = lidar.data.column("label").cast(pa.string())
        labels = pa.array(list(classes), pa.string()).take(pa.array(label))
        cameras = pa.array(list(matches.camera_names), pa.string()).take(pa.array(camera, mask=camera < 0))
        out = lidar.with_column("score", score).with_column("label", labels)
        out = out.with_column("fusion_matched_camera", cameras)
        out = out.with_column("fusion_source_label", source.combine_chunks()).filter(keep)
        unfused = keep & ~matched & ~rescue
        counts = {
            "fused": keep & bayes & ~overflow,
            "relabelled": keep & relabelled,
            "matched_unchanged": keep & matched & ~bayes & ~relabelled,
            "down_weighted": unfused & matches.visible,
            "unseen": unfused & ~matches.visible & ~no_camera,
        }
        if not self.clip_probabilities:
            counts["rule_overflow"] = keep & overflow
        if self.rescue_classes:
            counts["rescue_unmatched"] = keep & rescue & ~matched
        if (unfused & no_camera).any():  # counted apart from unseen: no camera rows at all for their samples
            counts["no_camera"] = unfused & no_camera
        counts["dropped"] = ~keep
        summary = StageSummary(self.name, class_counts(lidar, counts))
        return StageResult(self.stamp(out, *evidence_tables), (summary,))

    def __call__(self, lidar: Table, evidence: Evidence) -> StageResult:
        self.check_inputs(lidar, evidence)
        return self.fuse(lidar, self.match(lidar, evidence), evidence_tables=(evidence.boxes2d, evidence.rgb))

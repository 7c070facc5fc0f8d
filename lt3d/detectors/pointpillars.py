"""PointPillars (Lang et al., CVPR 2019): pillar encoder + SECOND-FPN + an anchor head.

Anchors: per class (its mean training size and height) at rotations 0 and pi/2 on every output
cell. Assignment per class by BEV IoU with yaw snapped to the nearest axis (SECOND's
approximation), thresholds by class size, plus each GT's best anchor. Losses: sigmoid focal on
every output (the hierarchy adds coarse and ``object`` targets), smooth L1 on the residuals with
the sin-difference on yaw, and a direction classifier (x 0.2). Decoding: the best fine class per
anchor, top ``max_candidates``, then rotated-BEV NMS within each class only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lt3d.bev_iou import axis_snapped_rects, rect_iou
from lt3d.detectors.base import ClassStats, local_count
from lt3d.detectors.config import AugmentConfig, LidarDetectorConfig, TrainConfig, cpu_presets
from lt3d.detectors.hierarchy import LabelSpace
from lt3d.detectors.models.anchor_head import ROTATIONS, AnchorHead, make_anchors
from lt3d.detectors.models.backbone import BackboneConfig, BEVEncoder
from lt3d.detectors.ops.coders import AnchorResidualCoder
from lt3d.detectors.ops.losses import sigmoid_focal_loss
from lt3d.detectors.ops.pillars import PillarGrid
from lt3d.detectors.ops.postprocess import finalize
from lt3d.detectors.plugin import LidarPlugin
from lt3d.detectors.types import Detections
from lt3d.geometry import wrap_angle
from lt3d.tables.schema import TableKind
from lt3d.taxonomy import Taxonomy

DIR_OFFSET = np.pi / 4
BOX_CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)  # then the two velocity terms


@dataclass(frozen=True)
class PointPillarsConfig(LidarDetectorConfig):
    """PointPillars options (the shared fields: ``LidarDetectorConfig``).

    Attributes:
        box_weight: weight of the box-residual loss.
        dir_weight: weight of the direction-classifier loss.
        velocity_weight: weight of the two velocity residuals (published: 0.2; the CPU presets'
            short schedules use 1.0, as CenterPoint's do).
    """

    box_weight: float = 1.0
    dir_weight: float = 0.2
    velocity_weight: float = 0.2


def pointpillars_presets() -> dict[str, PointPillarsConfig]:
    """``tiny`` and ``small`` mirror CenterPoint's encoders; ``full``: 0.25 m pillars, 64/128/256."""
    cpu = cpu_presets()
    tiny = PointPillarsConfig(
        grid=PillarGrid(pillar_m=0.4), backbone=cpu["tiny"][0], velocity_weight=1.0, train=cpu["tiny"][1]
    )
    small = replace(tiny, backbone=cpu["small"][0], train=cpu["small"][1])
    full = PointPillarsConfig(
        grid=PillarGrid(range_m=(-50.0, -50.0, -5.0, 50.0, 50.0, 3.0), pillar_m=0.25),
        backbone=BackboneConfig(
            pillar_channels=64,
            channels=(64, 128, 256),
            layers=(3, 5, 5),
            neck_channels=128,
            out_stride=2,
            lag_scale=10.0,
        ),
        train=TrainConfig(
            epochs=24, batch_size=4, lr=1e-3, nsweeps=10, augment=AugmentConfig(paste_per_class=(2, 4, 6))
        ),
    )
    return {"tiny": tiny, "small": small, "full": full}


def iou_thresholds(mean_lwh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(positive, negative) IoU thresholds per class by BEV footprint, after the KITTI/nuScenes
    configs: vehicles 0.6 / 0.45, people and two-wheelers 0.5 / 0.35, small objects 0.35 / 0.2.
    """
    area = mean_lwh[:, 0] * mean_lwh[:, 1]
    pos = np.where(area >= 4.0, 0.6, np.where(area >= 0.8, 0.5, 0.35))
    neg = np.where(area >= 4.0, 0.45, np.where(area >= 0.8, 0.35, 0.2))
    return pos, neg


@dataclass(frozen=True)
class AnchorTargets:
    """Per-anchor labels and the residuals of the positives (numpy, data-loader workers).

    Returns ``anchor_label`` (N,T) int64 per output column (1 positive, 0 negative, -1 ignored):
    column 0 compares each class-c anchor with the GT boxes of class c; with the hierarchy,
    column 1 with the GT of c's coarse class and column 2 with every GT box. The P fine positives
    get ``pos_index`` (P,), ``pos_code`` (P,9), ``pos_weight`` (P,9) (velocity weights 0 when
    unknown) and ``pos_dir`` (P,) direction bins.
    """

    anchors: np.ndarray  # (N,7)
    anchor_class: np.ndarray  # (N,)
    pos_iou: np.ndarray  # (C,)
    neg_iou: np.ndarray  # (C,)
    class_coarse: np.ndarray | None  # (C,) coarse index of each class, None without the hierarchy
    velocity_weight: float = 0.2

    @cached_property
    def _layout(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """The anchor grid, derived once from ``anchors``: cell-centre xs and ys (m), the cell size
        (m) and each anchor shape's (class x rotation) axis-snapped half-extents (A,2).
        """
        per_cell = len(self.pos_iou) * len(ROTATIONS)
        cells_xy = self.anchors[::per_cell, :2].astype(np.float64)
        xs, ys = np.unique(cells_xy[:, 0]), np.unique(cells_xy[:, 1])
        cell_m = float(xs[1] - xs[0]) if len(xs) > 1 else 1.0
        shape_rects = axis_snapped_rects(self.anchors[:per_cell][:, [0, 1, 3, 4, 6]])
        return xs, ys, cell_m, 0.5 * (shape_rects[:, 2:] - shape_rects[:, :2])

    def _candidate_pairs(self, rects: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(anchor, GT) index pairs whose axis-snapped rectangles may overlap: for each GT box and
        each anchor shape (class x rotation), the cells whose centres lie within the two
        half-extents (plus 1 mm of slack for rounding; the exact IoU decides). Replaces a dense
        anchors x GT matrix, nearly all zeros, with the few hundred pairs per box that matter.
        """
        xs, ys, cell_m, shape_half = self._layout
        per_cell = len(shape_half)
        box_half = 0.5 * (rects[:, 2:] - rects[:, :2])
        centre = 0.5 * (rects[:, 2:] + rects[:, :2])
        reach = box_half[:, None, :] + shape_half[None, :, :] + 1e-3  # (M, A, 2); overlap needs < reach
        lo = np.ceil((centre[:, None, :] - reach - [xs[0], ys[0]]) / cell_m).astype(np.int64)
        hi = np.floor((centre[:, None, :] + reach - [xs[0], ys[0]]) / cell_m).astype(np.int64)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, [len(xs) - 1, len(ys) - 1])
        n = np.clip(hi - lo + 1, 0, None)  # cells per axis
        count = (n[..., 0] * n[..., 1]).ravel()
        which = np.repeat(np.arange(len(count)), count)
        k = np.arange(len(which)) - np.repeat(np.cumsum(count) - count, count)
        gt, shape = np.divmod(which, per_cell)
        nx = n[..., 0].ravel()[which]
        ix = lo[..., 0].ravel()[which] + k % nx
        iy = lo[..., 1].ravel()[which] + k // nx
        return (iy * len(xs) + ix) * per_cell + shape, gt

    def _assign(self, anchor: np.ndarray, gt: np.ndarray, iou: np.ndarray) -> tuple[np.ndarray, ...]:
        """Assignment over positive-IoU (anchor, GT) pairs of one output column. Per anchor: its best
        GT (ties: the lower GT index) and positive / ignored by its class's thresholds; every GT
        also makes its best anchor of each class positive (ties: the lower anchor index).
        Returns (anchors, positive, ignored, best GT).
        """
        cls = self.anchor_class[anchor]
        first = np.lexsort((gt, -iou, anchor))
        head = first[np.r_[True, anchor[first][1:] != anchor[first][:-1]]]
        anchors, best, best_gt = anchor[head], iou[head], gt[head]
        pos = best >= self.pos_iou[cls[head]]
        key = gt * len(self.pos_iou) + cls
        per_gt = np.lexsort((anchor, -iou, key))
        forced = anchor[per_gt[np.r_[True, key[per_gt][1:] != key[per_gt][:-1]]]]
        pos |= np.isin(anchors, forced)
        ignore = (best >= self.neg_iou[cls[head]]) & ~pos
        return anchors, pos, ignore, best_gt

    def __call__(self, boxes: np.ndarray, labels: np.ndarray) -> dict[str, np.ndarray]:
        n = len(self.anchors)
        coarse = self.class_coarse
        columns = 1 if coarse is None else 3
        label = np.zeros((n, columns), dtype=np.int64)
        matched = np.full(n, -1, dtype=np.int64)
        rects = axis_snapped_rects(boxes[:, [0, 1, 3, 4, 6]])
        anchor, gt = self._candidate_pairs(rects)
        iou = rect_iou(axis_snapped_rects(self.anchors[anchor][:, [0, 1, 3, 4, 6]]), rects[gt])
        overlap = iou > 0
        anchor, gt, iou = anchor[overlap], gt[overlap], iou[overlap]
        anchor_class, gt_class = self.anchor_class[anchor], labels[gt]
        members = [gt_class == anchor_class]  # column 0: the anchor's own class
        if coarse is not None:  # 3 columns: the anchor class's coarse class, then every GT box
            members += [coarse[gt_class] == coarse[anchor_class], np.ones(len(gt), bool)]
        for col, keep in enumerate(members):
            if not keep.any():
                continue
            anchors, pos, ignore, best_gt = self._assign(anchor[keep], gt[keep], iou[keep])
            label[anchors[ignore], col] = -1
            label[anchors[pos], col] = 1
            if col == 0:
                matched[anchors[pos]] = best_gt[pos]
        pos_index = np.flatnonzero(label[:, 0] == 1)
        gt = boxes[matched[pos_index]]
        code = np.nan_to_num(AnchorResidualCoder().encode(gt, self.anchors[pos_index]))
        weight = np.tile(
            np.asarray(BOX_CODE_WEIGHTS + (self.velocity_weight,) * 2, dtype=np.float32), (len(pos_index), 1)
        )
        weight[:, 7:] *= np.isfinite(gt[:, 7:9])
        rot = np.mod(gt[:, 6] - DIR_OFFSET, 2 * np.pi)
        return {
            "anchor_label": label,
            "pos_index": pos_index,
            "pos_code": code.astype(np.float32),
            "pos_weight": weight,
            "pos_dir": (rot >= np.pi).astype(np.int64),
        }


class PointPillars(nn.Module):
    """Anchor-based pillar detector; the engine contract is in ``lt3d.detectors.base``."""

    anchors: torch.Tensor  # buffers, as mypy is to see them
    anchor_class: torch.Tensor

    def __init__(self, cfg: PointPillarsConfig, taxonomy: Taxonomy, class_stats: ClassStats):
        super().__init__()
        self.cfg = cfg
        self.grid = cfg.grid
        self.space = LabelSpace.build(taxonomy, cfg.hierarchy)
        self.encoder = BEVEncoder(cfg.grid, cfg.backbone)
        num_classes = len(taxonomy.classes)
        nx, ny = cfg.grid.size_xy
        stride = cfg.backbone.out_stride
        size_hw = (ny // stride, nx // stride)
        anchors = make_anchors(
            size_hw,
            (cfg.grid.range_m[0], cfg.grid.range_m[1]),
            cfg.grid.pillar_m * stride,
            class_stats.mean_lwh,
            class_stats.mean_z,
        )
        columns = 3 if cfg.hierarchy else 1
        self.head = AnchorHead(cfg.backbone.out_channels, num_classes * len(ROTATIONS), columns)
        self.register_buffer("anchors", torch.from_numpy(anchors), persistent=False)
        anchor_class = np.tile(np.repeat(np.arange(num_classes), len(ROTATIONS)), size_hw[0] * size_hw[1])
        self.register_buffer("anchor_class", torch.from_numpy(anchor_class), persistent=False)
        pos, neg = iou_thresholds(np.asarray(class_stats.mean_lwh))
        coarse = self.space.coarse_of - self.space.num_fine if cfg.hierarchy else None
        self.targets = AnchorTargets(anchors, anchor_class, pos, neg, coarse, cfg.velocity_weight)

    def forward(self, points: torch.Tensor, batch_index: torch.Tensor, batch_size: int) -> dict[str, torch.Tensor]:
        result: dict[str, torch.Tensor] = self.head(self.encoder(points, batch_index, batch_size))
        return result

    def loss(
        self,
        out: dict[str, torch.Tensor],
        targets: dict[str, torch.Tensor],
        count_mean: Callable[[torch.Tensor], torch.Tensor] = local_count,
    ) -> dict[str, torch.Tensor]:
        label = targets["anchor_label"]  # (B, N, T): 1 positive, 0 negative, -1 ignored
        num_pos = count_mean((label[..., 0] == 1).sum().to(out["cls"].dtype)).clamp(min=1.0)
        valid = (label >= 0).to(out["cls"].dtype)  # ignored anchors add nothing
        cls = sigmoid_focal_loss(out["cls"], (label == 1).to(out["cls"].dtype), weight=valid) / num_pos
        pb, pi = targets["pos_batch"], targets["pos_index"]
        raw, tgt = out["box"][pb, pi], targets["pos_code"]
        # sin-difference: sin(a - b) = sin a cos b - cos a sin b, compared term by term
        pred = torch.cat([raw[:, :6], (torch.sin(raw[:, 6]) * torch.cos(tgt[:, 6]))[:, None], raw[:, 7:]], dim=1)
        tgt = torch.cat([tgt[:, :6], (torch.cos(raw[:, 6]) * torch.sin(tgt[:, 6]))[:, None], tgt[:, 7:]], dim=1)
        box = (F.smooth_l1_loss(pred, tgt, reduction="none", beta=1.0 / 9.0) * targets["pos_weight"]).sum() / num_pos
        direction = F.cross_entropy(out["dir"][pb, pi], targets["pos_dir"], reduction="sum") / num_pos
        total = cls + self.cfg.box_weight * box + self.cfg.dir_weight * direction
        return {"loss": total, "cls": cls, "box": box, "dir": direction}

    @torch.no_grad()
    def detect(self, out: dict[str, torch.Tensor]) -> list[Detections]:
        cfg = self.cfg
        probs = torch.sigmoid(out["cls"])  # (B, N, T): own class, its coarse class, object
        scores = probs[..., 0]
        if cfg.hierarchy and cfg.inference_variant in ("coarse", "both"):
            scores = scores * probs[..., 1]
        if cfg.hierarchy and cfg.inference_variant in ("object", "both"):
            scores = scores * probs[..., 2]
        labels = self.anchor_class.expand_as(scores)
        coder = AnchorResidualCoder()
        results = []
        for i in range(len(scores)):
            top_scores, top = scores[i].topk(min(cfg.max_candidates, scores.shape[1]))
            keep = top_scores >= cfg.score_threshold
            top, top_scores = top[keep], top_scores[keep]
            boxes = coder.decode(out["box"][i, top], self.anchors[top])
            dir_bin = out["dir"][i, top].argmax(dim=1).to(boxes.dtype)
            rot = torch.remainder(boxes[:, 6] - DIR_OFFSET, np.pi)
            boxes[:, 6] = rot + DIR_OFFSET + np.pi * dir_bin
            bx, sc, lb = boxes.cpu().numpy(), top_scores.cpu().numpy(), labels[i, top].cpu().numpy()
            bx[:, 6] = wrap_angle(bx[:, 6])
            results.append(finalize(bx, sc, lb, cfg.grid, cfg.nms_iou, cfg.max_boxes))
        return results


class PointPillarsPlugin(LidarPlugin):
    """Registry entry for PointPillars."""

    name = "pointpillars"
    output_kind = TableKind.BOXES3D
    config_cls = PointPillarsConfig
    description = "PointPillars: per-class anchors from training statistics, direction classifier, hierarchy option"

    @staticmethod
    def presets() -> dict[str, PointPillarsConfig]:
        return pointpillars_presets()

    @staticmethod
    def build(cfg: PointPillarsConfig, taxonomy: Taxonomy, class_stats: ClassStats | None = None) -> PointPillars:
        if class_stats is None:
            raise ValueError("PointPillars needs the training split's class statistics for its anchors")
        return PointPillars(cfg, taxonomy, class_stats)

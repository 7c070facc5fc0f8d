"""PointPillars (Lang et al., CVPR 2019): pillar encoder + SECOND-FPN + an anchor head.

Anchors: per class (its mean training size and height) at rotations 0 and pi/2 on every output
cell. Assignment per class by BEV IoU with yaw snapped to the nearest axis (SECOND's
approximation), thresholds by class size, plus each GT's best anchor. Losses: sigmoid focal on
every output (the hierarchy adds coarse and ``object`` targets), smooth L1 on the residuals with
the sin-difference on yaw, and a direction classifier (x 0.2). Decoding: the best fine class per
anchor, top ``max_candidates``, then rotated-BEV NMS within each class only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lt3d.detectors.base import ClassStats
from lt3d.detectors.config import AugmentConfig, LidarDetectorConfig, TrainConfig, cpu_presets
from lt3d.detectors.hierarchy import LabelSpace
from lt3d.detectors.models.anchor_head import ROTATIONS, AnchorHead, make_anchors
from lt3d.detectors.models.backbone import BackboneConfig, BEVEncoder
from lt3d.detectors.ops.bev_iou import nearest_aligned_iou_bev
from lt3d.detectors.ops.coders import AnchorResidualCoder
from lt3d.detectors.ops.losses import sigmoid_focal_loss
from lt3d.detectors.ops.pillars import PillarGrid
from lt3d.detectors.ops.postprocess import finalize
from lt3d.detectors.types import Detections
from lt3d.geometry import wrap_angle
from lt3d.tables.schema import TableKind
from lt3d.taxonomy import Taxonomy

DIR_OFFSET = np.pi / 4
CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)


@dataclass(frozen=True)
class PointPillarsConfig(LidarDetectorConfig):
    """PointPillars options (the shared fields: ``LidarDetectorConfig``).

    Attributes:
        box_weight: weight of the box-residual loss.
        dir_weight: weight of the direction-classifier loss.
    """

    box_weight: float = 1.0
    dir_weight: float = 0.2


def pointpillars_presets() -> dict[str, PointPillarsConfig]:
    """``tiny`` and ``small`` mirror CenterPoint's encoders; ``full``: 0.25 m pillars, 64/128/256."""
    cpu = cpu_presets()
    tiny = PointPillarsConfig(grid=PillarGrid(pillar_m=0.4), backbone=cpu["tiny"][0], train=cpu["tiny"][1])
    small = replace(tiny, backbone=cpu["small"][0], train=cpu["small"][1])
    full = PointPillarsConfig(
        grid=PillarGrid(range_m=(-50.0, -50.0, -5.0, 50.0, 50.0, 3.0), pillar_m=0.25),
        backbone=BackboneConfig(pillar_channels=64, channels=(64, 128, 256), layers=(3, 5, 5), neck_channels=128,
                                out_stride=2),
        train=TrainConfig(epochs=24, batch_size=4, lr=1e-3, nsweeps=10, augment=AugmentConfig(paste_per_class=(2, 4, 6))),
    )
    return {"tiny": tiny, "small": small, "full": full}


def iou_thresholds(mean_lwh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(positive, negative) IoU thresholds per class by BEV footprint, after the KITTI/nuScenes
    configs: vehicles 0.6 / 0.45, people and two-wheelers 0.5 / 0.35, small objects 0.35 / 0.2."""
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

    def _assign(self, iou: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(anchors of class c) x (candidate GT) IoU -> (positive, ignored, best GT) per anchor."""
        best_gt = iou.argmax(axis=1)
        best = iou[np.arange(len(iou)), best_gt]
        pos = best >= self.pos_iou[c]
        forced = iou.argmax(axis=0)[iou.max(axis=0) > 0]  # every GT keeps its best anchor
        pos[forced] = True
        ignore = (best >= self.neg_iou[c]) & ~pos
        return pos, ignore, best_gt

    def __call__(self, boxes: np.ndarray, labels: np.ndarray) -> dict[str, np.ndarray]:
        n = len(self.anchors)
        columns = 1 if self.class_coarse is None else 3
        label = np.zeros((n, columns), dtype=np.int64)
        matched = np.full(n, -1, dtype=np.int64)
        bev = boxes[:, [0, 1, 3, 4, 6]]
        # Only anchors whose cell is near some GT box can overlap one: a cheap distance pre-filter
        # on the cells (anchors are laid out cell by cell, ``per_cell`` of them).
        per_cell = len(self.pos_iou) * len(ROTATIONS)
        cells_xy = self.anchors[::per_cell, :2]
        reach = 0.5 * np.hypot(boxes[:, 3], boxes[:, 4]) + 0.5 * np.hypot(self.anchors[:, 3], self.anchors[:, 4]).max()
        near_cells = np.zeros(len(cells_xy), dtype=bool)
        for start in range(0, len(boxes), 64):
            chunk = slice(start, start + 64)
            d2 = (cells_xy[:, None, 0] - boxes[None, chunk, 0]) ** 2 + (cells_xy[:, None, 1] - boxes[None, chunk, 1]) ** 2
            near_cells |= (d2 < reach[None, chunk] ** 2).any(axis=1)
        near_base = np.flatnonzero(near_cells) * per_cell
        for c in range(len(self.pos_iou)):
            idx_near = (near_base[:, None] + c * len(ROTATIONS) + np.arange(len(ROTATIONS))[None]).ravel()
            groups = [labels == c]
            if columns == 3:
                groups += [self.class_coarse[labels] == self.class_coarse[c], np.ones(len(labels), bool)]
            if not len(idx_near) or not len(boxes):
                continue
            # One IoU matrix per class; each column's GT set is a subset of its columns.
            iou_all = nearest_aligned_iou_bev(self.anchors[idx_near][:, [0, 1, 3, 4, 6]], bev)
            for col, members in enumerate(groups):
                if not members.any():
                    continue
                gts = np.flatnonzero(members)
                pos, ignore, best_gt = self._assign(iou_all[:, gts], c)
                label[idx_near[ignore], col] = -1
                label[idx_near[pos], col] = 1
                if col == 0:
                    matched[idx_near[pos]] = gts[best_gt[pos]]
        pos_index = np.flatnonzero(label[:, 0] == 1)
        gt = boxes[matched[pos_index]]
        code = np.nan_to_num(AnchorResidualCoder().encode(gt, self.anchors[pos_index]))
        weight = np.tile(np.asarray(CODE_WEIGHTS, dtype=np.float32), (len(pos_index), 1))
        weight[:, 7:] *= np.isfinite(gt[:, 7:9])
        rot = np.mod(gt[:, 6] - DIR_OFFSET, 2 * np.pi)
        return {"anchor_label": label, "pos_index": pos_index, "pos_code": code.astype(np.float32),
                "pos_weight": weight, "pos_dir": (rot >= np.pi).astype(np.int64)}


class PointPillars(nn.Module):
    """Anchor-based pillar detector; the engine contract is in ``lt3d.detectors.base``."""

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
        anchors = make_anchors(size_hw, (cfg.grid.range_m[0], cfg.grid.range_m[1]), cfg.grid.pillar_m * stride,
                               class_stats.mean_lwh, class_stats.mean_z)
        columns = 3 if cfg.hierarchy else 1
        self.head = AnchorHead(cfg.backbone.out_channels, num_classes * len(ROTATIONS), columns)
        self.register_buffer("anchors", torch.from_numpy(anchors), persistent=False)
        anchor_class = np.tile(np.repeat(np.arange(num_classes), len(ROTATIONS)), size_hw[0] * size_hw[1])
        self.register_buffer("anchor_class", torch.from_numpy(anchor_class), persistent=False)
        pos, neg = iou_thresholds(np.asarray(class_stats.mean_lwh))
        coarse = self.space.coarse_of - self.space.num_fine if cfg.hierarchy else None
        self.targets = AnchorTargets(anchors, anchor_class, pos, neg, coarse)

    def forward(self, points: torch.Tensor, batch_index: torch.Tensor, batch_size: int) -> dict[str, torch.Tensor]:
        return self.head(self.encoder(points, batch_index, batch_size))

    def loss(self, out: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], count_mean=lambda t: t) -> dict[str, torch.Tensor]:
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


class PointPillarsPlugin:
    """Registry entry for PointPillars."""

    name = "pointpillars"
    modality = "lidar"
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

"""FCOS3D (Wang et al., ICCVW 2021): monocular 3D boxes from one image, FCOS-style on FPN levels.

Each GT box (visible in the image, its 3D centre projecting inside it) is assigned to the FPN
level of its 2D size and to the cells within 1.5 strides of its *projected 3D centre* that lie in
its 2D box (a cell claimed by two boxes goes to the nearer centre). Per cell the head predicts the
class (sigmoid focal, hierarchy outputs as the LiDAR detectors), a centre-ness (a 2D Gaussian of
the distance to the projected centre, sigma 0.75 strides), the offset to the projected centre
(strides), the log depth (m), the log size relative to the class's mean size, the local yaw alpha
as (sin, cos) plus a 2-bin direction classifier (alpha >= 0 or not: when the regressed angle
disagrees with a confident bin it is turned by pi), the ground velocity in the camera frame
(vx, vz) and the nuScenes attribute. Score = P(class) x centre-ness. Boxes decode in the camera
frame; the engine moves them to the output frame with the camera pose and runs NMS within each
class per camera and then across the sample's cameras (``engine.detect_camera``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lt3d.bev_iou import nms_per_class
from lt3d.detectors.base import ClassStats, local_count
from lt3d.detectors.config import CameraDetectorConfig, camera_train_presets
from lt3d.detectors.hierarchy import LabelSpace, combine_scores
from lt3d.detectors.models.init import init_bias
from lt3d.detectors.models.resnet import ImageEncoder, ResNetConfig, level_locations
from lt3d.detectors.models.towers import conv_tower
from lt3d.detectors.ops.camera_boxes import local_yaw, project_centres
from lt3d.detectors.ops.levels import assign_levels, level_shape
from lt3d.detectors.ops.losses import sigmoid_focal_loss, weighted_l1
from lt3d.detectors.plugin import CameraPlugin
from lt3d.detectors.types import ATTRIBUTES, CameraFrame, Detections
from lt3d.tables.schema import TableKind
from lt3d.taxonomy import Taxonomy

# Regression code: offset u, v (strides), log depth, log size ratio l, w, h, sin alpha, cos alpha, vx, vz.
CODE_SIZE = 10
CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.05, 0.05)
CENTERNESS_SIGMA = 0.75  # strides


@dataclass(frozen=True)
class FCOS3DConfig(CameraDetectorConfig):
    """FCOS3D sizes (the shared fields: ``CameraDetectorConfig``).

    Attributes:
        head_convs: 3x3 convs of the classification and regression towers.
        radius_strides: centre-sampling radius around the projected centre.
        max_candidates: candidates decoded per image before NMS.
        bev_nms_iou: rotated BEV IoU of the per-camera and cross-camera NMS.
        dir_weight, attr_weight, centerness_weight: loss weights.
    """

    head_convs: int = 2
    radius_strides: float = 1.5
    max_candidates: int = 200
    bev_nms_iou: float = 0.2
    dir_weight: float = 0.2
    attr_weight: float = 0.2
    centerness_weight: float = 1.0
    max_boxes: int = 500


def fcos3d_presets() -> dict[str, FCOS3DConfig]:
    """``tiny``/``small``: the CenterNet2-lite encoders at 400x225; ``full``: ResNet-18 widths on
    800x450 with 4-conv towers (the paper: ResNet-101-DCN at 1600x900).
    """
    # tiny: measured 8 minutes on 2 cores. small: 8 x 4800 images, about 50 minutes at the
    # 13 images/s that the small network trains at with image loading (bench_detectors: 18.3
    # images/s for the model step; tiny trains at 0.71 of its model-step rate overall).
    train = camera_train_presets(6, 2000, 8, 4800)
    tiny = FCOS3DConfig(encoder=ResNetConfig(), train=train["tiny"], score_threshold=0.05)
    small = replace(
        tiny,
        encoder=ResNetConfig(stem_channels=24, channels=(32, 64, 128, 192), blocks=(1, 2, 2, 1), fpn_channels=96),
        train=train["small"],
    )
    full = FCOS3DConfig(
        encoder=ResNetConfig(stem_channels=64, channels=(64, 128, 256, 512), blocks=(2, 2, 2, 2), fpn_channels=256),
        image_wh=(800, 450),
        head_convs=4,
        level_ranges_px=((0.0, 80.0), (80.0, 160.0), (160.0, 1e5)),
        train=train["full"],
    )
    return {"tiny": tiny, "small": small, "full": full}


@dataclass(frozen=True)
class FCOS3DTargets:
    """Dense per-cell targets over all levels (numpy, in the data-loader workers).

    Returns ``label`` (L,) int64 fine class (-1 background), ``code`` (L,10) float32,
    ``code_weight`` (L,10), ``centerness`` (L,), ``dir`` (L,) int64, ``attr`` (L,) int64 (-1 none).
    """

    level_shapes: tuple[tuple[int, int], ...]
    strides: tuple[int, ...]
    level_ranges_px: tuple[tuple[float, float], ...]
    radius_strides: float
    mean_lwh: np.ndarray  # (C,3)

    def __call__(self, frame: CameraFrame) -> dict[str, np.ndarray]:
        n_cells = sum(h * w for h, w in self.level_shapes)
        label = np.full(n_cells, -1, np.int64)
        code = np.zeros((n_cells, CODE_SIZE), np.float32)
        weight = np.zeros((n_cells, CODE_SIZE), np.float32)
        centerness = np.zeros(n_cells, np.float32)
        direction = np.zeros(n_cells, np.int64)
        attr = np.full(n_cells, -1, np.int64)
        best = np.full(n_cells, np.inf)
        gt_boxes, labels, gt_2d = frame.gt()
        boxes, b2d = gt_boxes.astype(np.float64), gt_2d.astype(np.float64)
        h_img, w_img = frame.image.shape[:2]
        uv = project_centres(boxes[:, :3], frame.intrinsic) if len(boxes) else np.zeros((0, 2))
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w_img) & (uv[:, 1] >= 0) & (uv[:, 1] < h_img)
        sizes = np.sqrt(np.maximum(b2d[:, 2] - b2d[:, 0], 1) * np.maximum(b2d[:, 3] - b2d[:, 1], 1))
        levels = assign_levels(sizes, self.level_ranges_px)
        alpha = local_yaw(boxes[:, 6], boxes[:, 0], boxes[:, 2])
        start = 0
        for lv, ((lh, lw), s) in enumerate(zip(self.level_shapes, self.strides)):
            xs = (np.arange(lw) + 0.5) * s
            ys = (np.arange(lh) + 0.5) * s
            for j in np.flatnonzero(inside & (levels == lv)):
                u, v = uv[j]
                r = self.radius_strides * s
                cols = np.flatnonzero((np.abs(xs - u) <= r) & (xs >= b2d[j, 0]) & (xs <= b2d[j, 2]))
                rows = np.flatnonzero((np.abs(ys - v) <= r) & (ys >= b2d[j, 1]) & (ys <= b2d[j, 3]))
                if not len(cols) or not len(rows):  # a thin box: its centre cell alone
                    cols, rows = np.array([min(int(u // s), lw - 1)]), np.array([min(int(v // s), lh - 1)])
                yy, xx = np.meshgrid(rows, cols, indexing="ij")
                cells = start + (yy * lw + xx).reshape(-1)
                du, dv = ((u - xs[xx]) / s).reshape(-1), ((v - ys[yy]) / s).reshape(-1)
                dist = du**2 + dv**2
                take = dist < best[cells]
                cells, du, dv, dist = cells[take], du[take], dv[take], dist[take]
                best[cells] = dist
                c = labels[j]
                label[cells] = c
                code[cells] = np.array(
                    [
                        0,
                        0,
                        np.log(boxes[j, 2]),
                        *np.log(boxes[j, 3:6] / self.mean_lwh[c]),
                        np.sin(alpha[j]),
                        np.cos(alpha[j]),
                        np.nan_to_num(boxes[j, 7]),
                        np.nan_to_num(boxes[j, 8]),
                    ],
                    np.float32,
                )
                code[cells, 0], code[cells, 1] = du, dv
                weight[cells] = CODE_WEIGHTS
                if not np.isfinite(boxes[j, 7:9]).all():
                    weight[cells, 8:] = 0
                centerness[cells] = np.exp(-dist / (2 * CENTERNESS_SIGMA**2))
                direction[cells] = int(alpha[j] >= 0)
                attr[cells] = frame.attributes[j] if frame.attributes is not None else -1
            start += lh * lw
        return {
            "label": label,
            "code": code,
            "code_weight": weight,
            "centerness": centerness,
            "dir": direction,
            "attr": attr,
        }


class FCOS3D(nn.Module):
    """See the module docstring. ``forward(images)`` -> per-cell outputs over all levels."""

    mean_lwh: torch.Tensor  # buffers, as mypy is to see them

    def __init__(self, cfg: FCOS3DConfig, taxonomy: Taxonomy, stats: ClassStats):
        super().__init__()
        self.cfg = cfg
        self.space = LabelSpace.build(taxonomy, cfg.hierarchy)
        self.encoder = ImageEncoder(cfg.encoder)
        c = cfg.encoder.fpn_channels
        self.cls_tower = conv_tower(c, cfg.head_convs)
        self.reg_tower = conv_tower(c, cfg.head_convs)
        self.cls = nn.Conv2d(c, len(self.space.names), 3, padding=1)
        init_bias(self.cls, -4.6)
        self.centerness = nn.Conv2d(c, 1, 3, padding=1)
        self.reg = nn.Conv2d(c, CODE_SIZE, 3, padding=1)
        self.dir = nn.Conv2d(c, 2, 3, padding=1)
        self.attr = nn.Conv2d(c, len(ATTRIBUTES), 3, padding=1)
        self.scales = nn.Parameter(torch.ones(len(cfg.encoder.strides)))  # per-level scale of the regression
        self.register_buffer("mean_lwh", torch.as_tensor(np.asarray(stats.mean_lwh, dtype=np.float32)))
        w, h = cfg.image_wh
        self.level_shapes = tuple(level_shape(h, w, s) for s in cfg.encoder.strides)
        self.strides = cfg.encoder.strides
        self.targets = FCOS3DTargets(
            self.level_shapes,
            self.strides,
            cfg.level_ranges_px,
            cfg.radius_strides,
            np.asarray(stats.mean_lwh, dtype=np.float64),
        )

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        outs: dict[str, list[Any]] = {k: [] for k in ("cls", "centerness", "code", "dir", "attr")}
        for lv, f in enumerate(self.encoder(images)):
            tc, tr = self.cls_tower(f), self.reg_tower(f)
            outs["cls"].append(self.cls(tc).flatten(2).transpose(1, 2))
            outs["centerness"].append(self.centerness(tr).flatten(1))
            outs["code"].append((self.reg(tr) * self.scales[lv]).flatten(2).transpose(1, 2))
            outs["dir"].append(self.dir(tr).flatten(2).transpose(1, 2))
            outs["attr"].append(self.attr(tr).flatten(2).transpose(1, 2))
        return {k: torch.cat(v, 1) for k, v in outs.items()}

    def loss(
        self,
        out: dict[str, Any],
        targets: dict[str, Any],
        count_mean: Callable[[torch.Tensor], torch.Tensor] = local_count,
    ) -> dict[str, torch.Tensor]:
        label = targets["label"]
        pos = label >= 0
        num_pos = count_mean(pos.sum().to(out["cls"].dtype)).clamp(min=1.0)
        cls_target = torch.zeros_like(out["cls"])
        rows = torch.nonzero(pos)
        lit = torch.as_tensor(self.space.targets, device=label.device)[label[pos]]  # (P,T)
        cls_target[rows[:, 0:1], rows[:, 1:2], lit] = 1.0
        cls_loss = sigmoid_focal_loss(out["cls"], cls_target) / num_pos
        reg_loss = weighted_l1(out["code"][pos], targets["code"][pos], targets["code_weight"][pos]) / num_pos
        ctr_loss = (
            F.binary_cross_entropy_with_logits(out["centerness"][pos], targets["centerness"][pos], reduction="sum")
            / num_pos
        )
        dir_loss = F.cross_entropy(out["dir"][pos], targets["dir"][pos], reduction="sum") / num_pos
        has_attr = pos & (targets["attr"] >= 0)
        attr_loss = F.cross_entropy(out["attr"][has_attr], targets["attr"][has_attr], reduction="sum") / num_pos
        cfg = self.cfg
        total = (
            cls_loss
            + reg_loss
            + cfg.centerness_weight * ctr_loss
            + cfg.dir_weight * dir_loss
            + cfg.attr_weight * attr_loss
        )
        return {
            "loss": total,
            "cls": cls_loss,
            "box": reg_loss,
            "centerness": ctr_loss,
            "dir": dir_loss,
            "attr": attr_loss,
        }

    @torch.no_grad()
    def detect(self, out: dict[str, Any], batch: dict[str, Any]) -> list[Detections]:
        """Per image: boxes (K,9) in the *camera* frame (as ``CameraFrame.boxes``) with their
        attributes, after NMS within each class.
        """
        cfg = self.cfg
        probs = combine_scores(torch.sigmoid(out["cls"]).transpose(1, 2), self.space, cfg.inference_variant).transpose(
            1, 2
        )
        scores = probs * torch.sigmoid(out["centerness"])[..., None]
        b, n, k = scores.shape
        loc_parts, stride_parts = [], []
        for shape, s in zip(self.level_shapes, self.strides):
            loc = level_locations(shape, s, scores.device)
            loc_parts.append(loc)
            stride_parts.append(torch.full((len(loc),), float(s), device=scores.device))
        locs, strides = torch.cat(loc_parts), torch.cat(stride_parts)
        results = []
        for i in range(b):
            top, idx = scores[i].reshape(-1).topk(min(cfg.max_candidates, n * k))
            keep = top >= cfg.score_threshold
            top, idx = top[keep], idx[keep]
            cell, lab = idx // k, idx % k
            code = out["code"][i, cell]
            u = locs[cell, 0] + code[:, 0] * strides[cell]
            v = locs[cell, 1] + code[:, 1] * strides[cell]
            depth = torch.exp(code[:, 2].clamp(max=5.0))
            kmat = batch["intrinsic"][i]
            x = (u - kmat[0, 2]) / kmat[0, 0] * depth
            y = (v - kmat[1, 2]) / kmat[1, 1] * depth
            lwh = self.mean_lwh[lab] * torch.exp(code[:, 3:6].clamp(max=3.0))
            alpha = torch.atan2(code[:, 6], code[:, 7])
            d = out["dir"][i, cell]
            confident = (d.softmax(-1).max(-1).values > 0.6) & ((alpha >= 0) != (d.argmax(-1) == 1))
            alpha = torch.where(confident, alpha + torch.pi, alpha)
            theta = alpha + torch.atan2(depth, x)
            theta = torch.atan2(torch.sin(theta), torch.cos(theta))
            boxes = torch.stack([x, y, depth, lwh[:, 0], lwh[:, 1], lwh[:, 2], theta, code[:, 8], code[:, 9]], 1)
            boxes_np, scores_np, labels_np = boxes.cpu().numpy(), top.cpu().numpy(), lab.cpu().numpy()
            kept = nms_per_class(boxes_np[:, [0, 2, 3, 4, 6]], scores_np, labels_np, cfg.bev_nms_iou)
            attrs = out["attr"][i, cell[torch.as_tensor(kept, dtype=torch.long)]].argmax(-1).cpu().numpy()
            results.append(
                Detections(
                    boxes_np[kept].astype(np.float32),
                    scores_np[kept].astype(np.float32),
                    labels_np[kept].astype(np.int64),
                    attrs.astype(np.int64),
                )
            )
        return results


class FCOS3DPlugin(CameraPlugin):
    """Registry entry for FCOS3D."""

    name = "fcos3d"
    output_kind = TableKind.BOXES3D
    config_cls = FCOS3DConfig
    description = "FCOS3D: monocular 3D boxes per camera (ResNet + FPN, centre-ness, depth, local yaw)"

    @staticmethod
    def presets() -> dict[str, FCOS3DConfig]:
        return fcos3d_presets()

    @staticmethod
    def build(cfg: FCOS3DConfig, taxonomy: Taxonomy, class_stats: ClassStats | None = None) -> FCOS3D:
        if class_stats is None:
            raise ValueError("FCOS3D needs the training split's class statistics (mean sizes)")
        return FCOS3D(cfg, taxonomy, class_stats)

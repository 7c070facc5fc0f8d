"""CenterNet2-lite: a probabilistic two-stage 2D detector after Zhou et al., 2021.

First stage (class-agnostic CenterNet on FPN levels P2-P5): per cell an objectness heatmap
(Gaussian focal loss on Gaussians splatted at box centres, each box on the level of its size) and
the distances to the box's four sides (GIoU loss at cells near the centre). Its peaks are the
proposals, with objectness P(O). Second stage: ROI align (``ops.boxes2d.roi_align``, written with
``grid_sample``) of each proposal on the level of its size, two FC layers, a per-class sigmoid
classifier P(C | O) (fine + coarse + ``object`` outputs with the hierarchy) and a class-agnostic
box refinement.

Final score: sqrt(P(O) * P(C | O)). The paper writes the product P(O) P(C | O); its public code
(``MULT_PROPOSAL_SCORE``) ranks by the geometric mean, which orders detections identically within
a class (a monotone function of the product) but keeps the scores on the scale of either stage's
probabilities, so one score threshold suits both calibrations. ``class_score_weight`` w generalises
it to the weighted geometric mean P(O)^(1-w) P(C | O)^w (w = 0.5: the above), which does reorder:
w > 0.5 trusts the second stage, which has seen the pooled proposal, more than the first. NMS within each class per
image.
NMS is greedy, or with ``soft_nms_sigma`` > 0 Gaussian Soft-NMS (``ops.boxes2d.soft_nms_2d``).
With ``test_flip`` both stages also run on the horizontally mirrored image and its detections,
mirrored back, join that NMS (a two-view ensemble at twice the inference cost; it makes detection
equivariant to mirroring the input).
The second stage is trained with a sigmoid (multi-label) loss rather than the paper's softmax, so
that the hierarchy's coarse and ``object`` outputs can be supervised alongside the fine class.

With ``cascade_ious`` the second stage is a cascade, as in the paper (CenterNet2 = CenterNet
proposals + Cascade R-CNN, Cai and Vasconcelos 2018): each further stage pools the previous
stage's refined boxes, is trained with its own, higher foreground IoU, and refines them again; at
inference the boxes are the last stage's and P(C | O) is the mean of the stages' class
probabilities. Localisation is what the single stage lacks on the synthetic world: on val, the
class-agnostic AP@0.5 of the ``small`` model is 0.62 against 0.84 at IoU 0.1.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lt3d.detectors.base import ClassStats, local_count
from lt3d.detectors.config import CameraDetectorConfig, camera_train_presets
from lt3d.detectors.hierarchy import LabelSpace, combine_scores
from lt3d.detectors.models.init import init_bias
from lt3d.detectors.models.resnet import ImageEncoder, ResNetConfig, level_locations
from lt3d.detectors.models.towers import conv_tower
from lt3d.detectors.ops.boxes2d import box_area, box_iou, clip_boxes, giou_loss, nms_2d, roi_align, soft_nms_2d
from lt3d.detectors.ops.heatmap import draw_gaussian, gaussian_radius
from lt3d.detectors.ops.levels import assign_levels, level_shape
from lt3d.detectors.ops.losses import gaussian_focal_loss
from lt3d.detectors.ops.peaks import is_peak
from lt3d.detectors.plugin import CameraPlugin
from lt3d.detectors.types import CameraFrame, Detections2D
from lt3d.tables.schema import TableKind
from lt3d.taxonomy import Taxonomy

DELTA_SCALE = (0.1, 0.1, 0.2, 0.2)  # the usual (dx, dy, dw, dh) normalisation of box refinements


@dataclass(frozen=True)
class CenterNet2Config(CameraDetectorConfig):
    """CenterNet2-lite sizes (the shared fields: ``CameraDetectorConfig``).

    Attributes:
        head_convs: 3x3 convs of the first-stage head tower.
        proposals_train, proposals_test: first-stage proposals per image.
        proposal_nms_iou: class-agnostic NMS of the proposals.
        roi_size: ROI align output size; roi_hidden: width of the two FC layers.
        roi_sampling_ratio: bilinear samples per bin side in ROI align (torchvision's
            ``sampling_ratio``); 1 samples each bin at its centre, at a quarter of the cost of 2.
        rois_per_image: proposals sampled per image for the second stage's loss, at most
            ``positive_fraction`` of them positive (IoU >= ``fg_iou`` with a GT box).
        max_objects: GT boxes per image kept for the second stage.
        test_flip: at inference, also detect on the mirrored image (module docstring).
        class_score_weight: w of the final score P(O)^(1-w) P(C | O)^w (module docstring).
        soft_nms_sigma: > 0: the final per-class NMS is Gaussian Soft-NMS with this sigma (0.5 is
            the Soft-NMS paper's); 0: greedy NMS at ``nms_iou``.
        cascade_ious: the foreground IoU of each further refinement stage after the first (whose
            is ``fg_iou``), increasing; empty: one stage (module docstring).
    """

    head_convs: int = 2
    proposals_train: int = 128
    proposals_test: int = 128
    proposal_nms_iou: float = 0.9
    roi_size: int = 7
    roi_hidden: int = 256
    roi_sampling_ratio: int = 2
    rois_per_image: int = 128
    positive_fraction: float = 0.25
    fg_iou: float = 0.5
    max_objects: int = 100
    test_flip: bool = False
    soft_nms_sigma: float = 0.0
    class_score_weight: float = 0.5
    cascade_ious: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        ious = (self.fg_iou, *self.cascade_ious)
        if not all(0 < a < b < 1 for a, b in zip(ious, ious[1:])) or not all(0 < v < 1 for v in ious):
            raise ValueError(
                f"cascade_ious must increase from fg_iou ({self.fg_iou}) and stay below 1, "
                f"got {list(self.cascade_ious)}"
            )


def centernet2_presets() -> dict[str, CenterNet2Config]:
    """``tiny``: a 4-stage ResNet of widths 24-144, a 64-wide FPN P2-P5, 400x225 input; ``small``:
    wider (32-192, 96-wide FPN), with the test-time flip, Soft-NMS and class score weight 0.8 (chosen
    on the synthetic world's train split, README); ``full``: ResNet-18 widths with 2 blocks per
    stage on 800x450 input.
    """
    # tiny: measured 9.4 minutes on 2 cores. small: 6 x 1760 images, sized to about 55 minutes at
    # the 3.2 images/s (whole run) measured on 2026-12-17's 2 cores (AMD EPYC, Zen 2: about 2.3x
    # slower for these convolutions than the machine the tiny schedule was measured on); its loss was
    # still falling at the end of the 6 x 1600 schedule, so the hour's remaining minutes go to images.
    # One sample per ROI bin costs a quarter of four; the ROIs are small (median GT 16 px tall: 4
    # cells on P2), so 7x7 centre samples already cover each cell.
    train = camera_train_presets(4, 1400, 6, 1760)
    # Four levels from stride 4: distant pedestrians and cones are a few pixels wide at 400x225, and
    # two of them often share a stride-8 cell (one centre peak each is all a cell can give).
    ranges = ((0.0, 16.0), (16.0, 40.0), (40.0, 80.0), (80.0, 1e5))
    tiny = CenterNet2Config(encoder=ResNetConfig(out_stages=4), level_ranges_px=ranges, train=train["tiny"])
    small = replace(
        tiny,
        encoder=ResNetConfig(
            stem_channels=24, channels=(32, 64, 128, 192), blocks=(1, 2, 2, 1), fpn_channels=96, out_stages=4
        ),
        roi_hidden=384,
        roi_sampling_ratio=1,
        test_flip=True,
        soft_nms_sigma=0.5,
        class_score_weight=0.8,
        train=train["small"],
    )
    full = CenterNet2Config(
        encoder=ResNetConfig(
            stem_channels=64, channels=(64, 128, 256, 512), blocks=(2, 2, 2, 2), fpn_channels=256, out_stages=4
        ),
        image_wh=(800, 450),
        proposals_test=256,
        level_ranges_px=tuple((2 * lo, 2 * hi) for lo, hi in ranges),
        roi_hidden=1024,
        train=train["full"],
    )
    return {"tiny": tiny, "small": small, "full": full}


@dataclass(frozen=True)
class CenterNet2Targets:
    """First-stage heatmap / side-distance targets and padded GT for the second stage (numpy).

    Returns ``heatmap`` (L,) over all levels' cells, ``ltrb`` (L,4) pixels, ``reg_weight`` (L,),
    ``gt_boxes`` (max_objects,4) and ``gt_labels`` (max_objects,) (-1 padding).
    """

    level_shapes: tuple[tuple[int, int], ...]
    strides: tuple[int, ...]
    level_ranges_px: tuple[tuple[float, float], ...]
    max_objects: int
    reg_min_heat: float = 0.5

    def __call__(self, frame: CameraFrame) -> dict[str, np.ndarray]:
        _, labels, gt_2d = frame.gt()
        boxes = gt_2d.astype(np.float64)
        w = boxes[:, 2] - boxes[:, 0]
        h = boxes[:, 3] - boxes[:, 1]
        ok = (w >= 1) & (h >= 1)
        boxes, labels, w, h = boxes[ok], labels[ok], w[ok], h[ok]
        order = np.argsort(-(w * h), kind="stable")  # small boxes drawn last own the shared cells
        boxes, labels, w, h = boxes[order], labels[order], w[order], h[order]
        levels = assign_levels(np.sqrt(w * h), self.level_ranges_px)
        heat_maps, ltrb_maps, weight_maps = [], [], []
        for lv, ((lh, lw), stride) in enumerate(zip(self.level_shapes, self.strides)):
            heat = np.zeros((lh, lw), np.float32)
            owner_heat = np.zeros((lh, lw), np.float32)
            ltrb = np.zeros((lh, lw, 4), np.float32)
            weight = np.zeros((lh, lw), np.float32)
            xs = (np.arange(lw) + 0.5) * stride
            ys = (np.arange(lh) + 0.5) * stride
            for j in np.flatnonzero(levels == lv):
                cx, cy = (boxes[j, 0] + boxes[j, 2]) / 2 / stride, (boxes[j, 1] + boxes[j, 3]) / 2 / stride
                ix, iy = min(int(cx), lw - 1), min(int(cy), lh - 1)
                radius = max(1, int(gaussian_radius(np.array([h[j] / stride]), np.array([w[j] / stride]), 0.7)[0]))
                single = np.zeros_like(heat)
                draw_gaussian(single, ix, iy, radius)
                np.maximum(heat, single, out=heat)
                inside = (
                    (xs[None, :] > boxes[j, 0])
                    & (xs[None, :] < boxes[j, 2])
                    & (ys[:, None] > boxes[j, 1])
                    & (ys[:, None] < boxes[j, 3])
                )
                take = inside & (single >= self.reg_min_heat) & (single >= owner_heat)
                take[iy, ix] = True  # the centre cell always regresses its own box
                owner_heat[take] = single[take]
                yy, xx = np.nonzero(take)
                ltrb[yy, xx] = np.stack(
                    [xs[xx] - boxes[j, 0], ys[yy] - boxes[j, 1], boxes[j, 2] - xs[xx], boxes[j, 3] - ys[yy]], axis=1
                )
                weight[yy, xx] = single[yy, xx]
            heat_maps.append(heat.reshape(-1))
            ltrb_maps.append(ltrb.reshape(-1, 4))
            weight_maps.append(weight.reshape(-1))
        gt_boxes = np.zeros((self.max_objects, 4), np.float32)
        gt_labels = np.full(self.max_objects, -1, np.int64)
        n = min(len(boxes), self.max_objects)
        gt_boxes[:n], gt_labels[:n] = boxes[:n], labels[:n]
        return {
            "heatmap": np.concatenate(heat_maps),
            "ltrb": np.concatenate(ltrb_maps),
            "reg_weight": np.concatenate(weight_maps),
            "gt_boxes": gt_boxes,
            "gt_labels": gt_labels,
        }


def stage_delta_scale(stage: int) -> tuple[float, ...]:
    """The delta normalisation of refinement stage ``stage`` (0 first): Cascade R-CNN's, which
    halves and thirds it for the later stages, whose boxes are already closer to their GT.
    """
    return tuple(v / (stage + 1) for v in DELTA_SCALE)


def encode_deltas(
    proposals: torch.Tensor, targets: torch.Tensor, scale: tuple[float, ...] = DELTA_SCALE
) -> torch.Tensor:
    pw, ph = (proposals[:, 2] - proposals[:, 0]).clamp(min=1e-3), (proposals[:, 3] - proposals[:, 1]).clamp(min=1e-3)
    tw, th = (targets[:, 2] - targets[:, 0]).clamp(min=1e-3), (targets[:, 3] - targets[:, 1]).clamp(min=1e-3)
    d = torch.stack(
        [
            ((targets[:, 0] + targets[:, 2]) - (proposals[:, 0] + proposals[:, 2])) / 2 / pw,
            ((targets[:, 1] + targets[:, 3]) - (proposals[:, 1] + proposals[:, 3])) / 2 / ph,
            torch.log(tw / pw),
            torch.log(th / ph),
        ],
        dim=1,
    )
    return d / d.new_tensor(scale)


def decode_deltas(
    proposals: torch.Tensor, deltas: torch.Tensor, scale: tuple[float, ...] = DELTA_SCALE
) -> torch.Tensor:
    d = deltas * deltas.new_tensor(scale)
    pw, ph = proposals[:, 2] - proposals[:, 0], proposals[:, 3] - proposals[:, 1]
    cx = (proposals[:, 0] + proposals[:, 2]) / 2 + d[:, 0] * pw
    cy = (proposals[:, 1] + proposals[:, 3]) / 2 + d[:, 1] * ph
    w, h = pw * torch.exp(d[:, 2].clamp(max=4.0)), ph * torch.exp(d[:, 3].clamp(max=4.0))
    return torch.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], dim=1)


class RoiStage(nn.Module):
    """One refinement stage of the cascade: two FC layers on the pooled ROI, a per-class
    classifier and a class-agnostic box refinement.
    """

    def __init__(self, in_features: int, hidden: int, num_outputs: int):
        super().__init__()
        self.fc = nn.Sequential(
            nn.Flatten(),
            nn.Linear(in_features, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, hidden),
            nn.ReLU(inplace=True),
        )
        self.cls = nn.Linear(hidden, num_outputs)
        self.box = nn.Linear(hidden, 4)
        nn.init.constant_(self.cls.bias, -2.0)
        nn.init.normal_(self.box.weight, std=0.001)
        nn.init.zeros_(self.box.bias)

    def forward(self, pooled: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        hidden = self.fc(pooled)
        return self.cls(hidden), self.box(hidden)


class CenterNet2(nn.Module):
    """See the module docstring. ``forward(images)`` -> first-stage outputs and the FPN levels;
    ``loss`` runs the second stage on sampled proposals; ``detect`` both stages. In eval mode with
    ``test_flip``, ``forward`` also returns the mirrored image's outputs under ``flipped``.
    """

    def __init__(self, cfg: CenterNet2Config, taxonomy: Taxonomy):
        super().__init__()
        self.cfg = cfg
        self.space = LabelSpace.build(taxonomy, cfg.hierarchy)
        self.encoder = ImageEncoder(cfg.encoder)
        c = cfg.encoder.fpn_channels
        self.tower = conv_tower(c, cfg.head_convs)
        self.heat = nn.Conv2d(c, 1, 3, padding=1)
        self.sides = nn.Conv2d(c, 4, 3, padding=1)
        init_bias(self.heat, -4.6)  # prior objectness 0.01
        self.roi_fc = nn.Sequential(
            nn.Flatten(),
            nn.Linear(c * cfg.roi_size**2, cfg.roi_hidden),
            nn.ReLU(inplace=True),
            nn.Linear(cfg.roi_hidden, cfg.roi_hidden),
            nn.ReLU(inplace=True),
        )
        self.roi_cls = nn.Linear(cfg.roi_hidden, len(self.space.names))
        self.roi_box = nn.Linear(cfg.roi_hidden, 4)
        nn.init.constant_(self.roi_cls.bias, -2.0)
        nn.init.normal_(self.roi_box.weight, std=0.001)
        nn.init.zeros_(self.roi_box.bias)
        # The cascade's further stages (the first keeps its roi_* names, so one-stage checkpoints load).
        self.cascade = nn.ModuleList(
            RoiStage(c * cfg.roi_size**2, cfg.roi_hidden, len(self.space.names)) for _ in cfg.cascade_ious
        )
        w, h = cfg.image_wh
        self.level_shapes = tuple(level_shape(h, w, s) for s in cfg.encoder.strides)
        self.strides = cfg.encoder.strides
        self.targets = CenterNet2Targets(self.level_shapes, self.strides, cfg.level_ranges_px, cfg.max_objects)

    def forward(self, images: torch.Tensor) -> dict[str, Any]:
        out = self._first_stage(images)
        if self.cfg.test_flip and not self.training:
            out["flipped"] = self._first_stage(images.flip(-1))
        return out

    def _first_stage(self, images: torch.Tensor) -> dict[str, Any]:
        feats = self.encoder(images)
        heat, sides = [], []
        for f in feats:
            t = self.tower(f)
            heat.append(self.heat(t).flatten(1))
            sides.append(self.sides(t).flatten(2).transpose(1, 2))
        return {"heatmap": torch.cat(heat, 1), "sides": torch.cat(sides, 1), "features": feats}

    def _locations(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(L,2) cell centres, (L,) stride and (L,) level of every cell of every level."""
        locs, strides, levels = [], [], []
        for lv, (shape, s) in enumerate(zip(self.level_shapes, self.strides)):
            loc = level_locations(shape, s, device)
            locs.append(loc)
            strides.append(torch.full((len(loc),), float(s), device=device))
            levels.append(torch.full((len(loc),), lv, dtype=torch.long, device=device))
        return torch.cat(locs), torch.cat(strides), torch.cat(levels)

    def _ltrb(self, sides: torch.Tensor, strides: torch.Tensor) -> torch.Tensor:
        return F.softplus(sides) * strides[None, :, None]

    @torch.no_grad()
    def proposals(self, out: dict[str, Any], k: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per image: (P,4) proposal boxes (input pixels) and (P,) objectness, after NMS."""
        locs, strides, _ = self._locations(out["heatmap"].device)
        prob = torch.sigmoid(out["heatmap"])
        # Peaks: a cell that is the maximum of its 3x3 neighbourhood on its own level.
        peaks, start = [], 0
        for lh, lw in self.level_shapes:
            p = prob[:, start : start + lh * lw].view(-1, 1, lh, lw)
            peaks.append(is_peak(p).flatten(1))
            start += lh * lw
        scores = prob * torch.cat(peaks, 1)
        ltrb = self._ltrb(out["sides"], strides)
        w, h = self.cfg.image_wh
        result = []
        for b in range(len(prob)):
            top, idx = scores[b].topk(min(k, scores.shape[1]))
            c = locs[idx]
            boxes = clip_boxes(torch.cat([c - ltrb[b, idx, :2], c + ltrb[b, idx, 2:]], dim=1), w, h)
            ok = (box_area(boxes) > 0) & (top > 0)
            boxes, top = boxes[ok], top[ok]
            keep = nms_2d(boxes, top, torch.zeros_like(top, dtype=torch.long), self.cfg.proposal_nms_iou)
            result.append((boxes[keep], top[keep]))
        return result

    def _roi_outputs(
        self, feats: list[torch.Tensor], rois: torch.Tensor, roi_batch: torch.Tensor, stage: int = 0
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(R,K) class logits and (R,4) box deltas of cascade stage ``stage`` (0: the first) at ``rois``."""
        sizes = torch.sqrt(box_area(rois).clamp(min=1.0)).detach().cpu().numpy()
        levels = torch.from_numpy(assign_levels(sizes, self.cfg.level_ranges_px)).to(rois.device)
        pooled = feats[0].new_zeros((len(rois), feats[0].shape[1], self.cfg.roi_size, self.cfg.roi_size))
        for lv, (f, s) in enumerate(zip(feats, self.strides)):
            sel = torch.nonzero(levels == lv).squeeze(1)
            if len(sel):
                # .to: under autocast the pyramid's levels may come out in different dtypes.
                pooled[sel] = roi_align(
                    f, rois[sel], roi_batch[sel], s, self.cfg.roi_size, self.cfg.roi_sampling_ratio
                ).to(pooled.dtype)
        if self.cascade and torch.is_grad_enabled():
            # Cascade R-CNN's gradient scaling: the stages share the pyramid, which gets the mean
            # of their gradients rather than the sum.
            scale = 1.0 / (1 + len(self.cascade))
            pooled = pooled * scale + pooled.detach() * (1 - scale)
        if stage:
            logits, deltas = self.cascade[stage - 1](pooled)
            return logits, deltas
        hidden = self.roi_fc(pooled)
        return self.roi_cls(hidden), self.roi_box(hidden)

    def _cascade_targets(
        self,
        rois: torch.Tensor,
        roi_batch: torch.Tensor,
        targets: dict[str, Any],
        fg_iou: float,
        scale: tuple[float, ...],
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(R,K) class targets, (P,4) delta targets of the positives and (R,) positive mask of the
        ROIs a later stage refines: each ROI takes its best GT of its image at IoU >= ``fg_iou``.
        """
        label_targets = torch.as_tensor(self.space.targets, device=rois.device)
        cls_t = torch.zeros((len(rois), len(self.space.names)), device=rois.device)
        is_pos = torch.zeros(len(rois), dtype=torch.bool, device=rois.device)
        matched = torch.zeros((len(rois), 4), device=rois.device)
        for b in range(len(targets["gt_labels"])):
            rows = torch.nonzero(roi_batch == b).squeeze(1)
            valid = targets["gt_labels"][b] >= 0
            gt_boxes, gt_labels = targets["gt_boxes"][b][valid], targets["gt_labels"][b][valid]
            if not len(rows) or not len(gt_boxes):
                continue
            iou, match = box_iou(rois[rows], gt_boxes).max(dim=1)
            hit = iou >= fg_iou
            pos, match = rows[hit], match[hit]
            is_pos[pos] = True
            matched[pos] = gt_boxes[match]
            cls_t[pos[:, None], label_targets[gt_labels[match]]] = 1.0
        return cls_t, encode_deltas(rois[is_pos], matched[is_pos], scale), is_pos

    def loss(
        self,
        out: dict[str, Any],
        targets: dict[str, Any],
        count_mean: Callable[[torch.Tensor], torch.Tensor] = local_count,
    ) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        heat_t = targets["heatmap"]
        num_objects = count_mean((heat_t >= 1.0).sum().to(heat_t.dtype)).clamp(min=1.0)
        heat_loss = gaussian_focal_loss(out["heatmap"], heat_t) / num_objects
        _, strides, _ = self._locations(heat_t.device)
        weight = targets["reg_weight"]
        pos = weight > 0
        locs, _, _ = self._locations(heat_t.device)
        ltrb = self._ltrb(out["sides"], strides)
        centres = locs[None].expand(len(weight), -1, -1)
        pred_boxes = torch.cat([centres - ltrb[..., :2], centres + ltrb[..., 2:]], -1)[pos]
        t = targets["ltrb"][pos]
        target_boxes = torch.cat([centres[pos] - t[:, :2], centres[pos] + t[:, 2:]], -1)
        reg_norm = count_mean(weight.sum()).clamp(min=1.0)
        reg_loss = (giou_loss(pred_boxes, target_boxes) * weight[pos]).sum() / reg_norm
        # Second stage on sampled proposals (+ the GT boxes themselves, as CenterNet2 does).
        props = self.proposals(out, cfg.proposals_train)
        gen = torch.Generator().manual_seed(int(heat_t.sum().item() * 1000) % (2**31))
        roi_parts: list[torch.Tensor] = []
        batch_parts: list[torch.Tensor] = []
        cls_parts: list[torch.Tensor] = []
        delta_t: list[torch.Tensor] = []
        pos_parts: list[torch.Tensor] = []
        label_targets = torch.as_tensor(self.space.targets, device=heat_t.device)
        for b, (boxes, _) in enumerate(props):
            valid = targets["gt_labels"][b] >= 0
            gt_boxes, gt_labels = targets["gt_boxes"][b][valid], targets["gt_labels"][b][valid]
            cand = torch.cat([boxes, gt_boxes])
            if len(gt_boxes):
                iou, match = box_iou(cand, gt_boxes).max(dim=1)
            else:
                iou, match = cand.new_zeros(len(cand)), torch.zeros(len(cand), dtype=torch.long, device=cand.device)
            positive = iou >= cfg.fg_iou
            pos_idx, neg_idx = torch.nonzero(positive).squeeze(1), torch.nonzero(~positive).squeeze(1)
            n_pos = min(len(pos_idx), int(cfg.rois_per_image * cfg.positive_fraction))
            pos_idx = pos_idx[torch.randperm(len(pos_idx), generator=gen)[:n_pos].to(pos_idx.device)]
            neg_idx = neg_idx[
                torch.randperm(len(neg_idx), generator=gen)[: cfg.rois_per_image - n_pos].to(neg_idx.device)
            ]
            sel = torch.cat([pos_idx, neg_idx])
            roi_parts.append(cand[sel])
            batch_parts.append(torch.full((len(sel),), b, dtype=torch.long, device=cand.device))
            target = torch.zeros((len(sel), len(self.space.names)), device=cand.device)
            if n_pos:
                lab = gt_labels[match[pos_idx]]
                target[torch.arange(n_pos, device=cand.device)[:, None], label_targets[lab]] = 1.0
                delta_t.append(encode_deltas(cand[pos_idx], gt_boxes[match[pos_idx]]))
            cls_parts.append(target)
            pos_parts.append(torch.arange(len(sel), device=cand.device) < n_pos)
        rois, roi_batch = torch.cat(roi_parts), torch.cat(batch_parts)
        cls_t, is_pos = torch.cat(cls_parts), torch.cat(pos_parts)
        cls_logits, deltas = self._roi_outputs(out["features"], rois.detach(), roi_batch)
        n_rois = count_mean(torch.tensor(float(len(rois)), device=rois.device)).clamp(min=1.0)
        cls_loss = F.binary_cross_entropy_with_logits(cls_logits, cls_t, reduction="sum") / n_rois
        if delta_t:
            box_loss = F.smooth_l1_loss(deltas[is_pos], torch.cat(delta_t), beta=1 / 9, reduction="sum") / n_rois
        else:
            box_loss = deltas.sum() * 0.0
        stage_rois = rois.detach()
        for stage, fg_iou in enumerate(cfg.cascade_ious, start=1):
            # The previous stage's refined boxes, detached (Cascade R-CNN), with this stage's IoU.
            stage_rois = clip_boxes(
                decode_deltas(stage_rois, deltas.detach(), stage_delta_scale(stage - 1)), *cfg.image_wh
            )
            scale = stage_delta_scale(stage)
            stage_cls_t, stage_delta_t, stage_pos = self._cascade_targets(stage_rois, roi_batch, targets, fg_iou, scale)
            stage_logits, deltas = self._roi_outputs(out["features"], stage_rois, roi_batch, stage)
            cls_loss = (
                cls_loss + F.binary_cross_entropy_with_logits(stage_logits, stage_cls_t, reduction="sum") / n_rois
            )
            box_loss = box_loss + (
                F.smooth_l1_loss(deltas[stage_pos], stage_delta_t, beta=1 / 9, reduction="sum") / n_rois
                if stage_pos.any()
                else deltas.sum() * 0.0
            )
        total = heat_loss + reg_loss + cls_loss + box_loss
        return {"loss": total, "heatmap": heat_loss, "giou": reg_loss, "roi_cls": cls_loss, "roi_box": box_loss}

    @torch.no_grad()
    def _scored_rois(self, out: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Both stages on one view: (R,4) refined boxes (input pixels, clipped), (R,) their image and
        (R,K) per-class scores P(O)^(1-w) P(C | O)^w.
        """
        cfg = self.cfg
        props = self.proposals(out, cfg.proposals_test)
        rois = torch.cat([p[0] for p in props])
        roi_batch = torch.cat(
            [torch.full((len(p[0]),), b, dtype=torch.long, device=rois.device) for b, p in enumerate(props)]
        )
        objectness = torch.cat([p[1] for p in props])
        cls_logits, deltas = self._roi_outputs(out["features"], rois, roi_batch)
        probs = torch.sigmoid(cls_logits)
        boxes = clip_boxes(decode_deltas(rois, deltas), *cfg.image_wh)
        for stage in range(1, 1 + len(cfg.cascade_ious)):
            cls_logits, deltas = self._roi_outputs(out["features"], boxes, roi_batch, stage)
            probs = probs + torch.sigmoid(cls_logits)
            boxes = clip_boxes(decode_deltas(boxes, deltas, stage_delta_scale(stage)), *cfg.image_wh)
        probs = probs / (1 + len(cfg.cascade_ious))  # the stages' mean (/ 1 is exact: one stage keeps its bits)
        class_prob = combine_scores(probs, self.space, cfg.inference_variant)
        w_cls = cfg.class_score_weight
        if w_cls == 0.5:  # the geometric mean as before the weight existed, bit for bit
            scores = torch.sqrt(objectness[:, None] * class_prob)
        else:
            scores = objectness[:, None] ** (1 - w_cls) * class_prob**w_cls
        return boxes, roi_batch, scores

    @torch.no_grad()
    def detect(self, out: dict[str, Any], batch: dict[str, Any] | None = None) -> list[Detections2D]:
        """Per image: boxes in *input* pixels (the engine rescales them to the original image)."""
        cfg = self.cfg
        boxes, roi_batch, scores = self._scored_rois(out)
        if "flipped" in out:
            f_boxes, f_batch, f_scores = self._scored_rois(out["flipped"])
            f_boxes[:, [0, 2]] = cfg.image_wh[0] - f_boxes[:, [2, 0]]  # back into the unmirrored image
            boxes, roi_batch, scores = (
                torch.cat([boxes, f_boxes]),
                torch.cat([roi_batch, f_batch]),
                torch.cat([scores, f_scores]),
            )
        results = []
        for b in range(len(out["heatmap"])):
            sel = torch.nonzero(roi_batch == b).squeeze(1)
            s = scores[sel]
            r, k = torch.nonzero(s >= cfg.score_threshold, as_tuple=True)
            cand_boxes, cand_scores, cand_labels = boxes[sel][r], s[r, k], k
            ok = box_area(cand_boxes) > 0
            cand_boxes, cand_scores, cand_labels = cand_boxes[ok], cand_scores[ok], cand_labels[ok]
            if cfg.soft_nms_sigma > 0:
                keep, kept_scores = soft_nms_2d(
                    cand_boxes, cand_scores, cand_labels, cfg.soft_nms_sigma, cfg.score_threshold, cfg.max_boxes
                )
            else:
                keep = nms_2d(cand_boxes, cand_scores, cand_labels, cfg.nms_iou)[: cfg.max_boxes]
                kept_scores = cand_scores[keep]
            results.append(
                Detections2D(
                    cand_boxes[keep].cpu().numpy().astype(np.float32),
                    kept_scores.cpu().numpy().astype(np.float32),
                    cand_labels[keep].cpu().numpy().astype(np.int64),
                )
            )
        return results


class CenterNet2Plugin(CameraPlugin):
    """Registry entry for CenterNet2-lite."""

    name = "centernet2"
    output_kind = TableKind.BOXES2D
    config_cls = CenterNet2Config
    description = "CenterNet2-lite: class-agnostic centre proposals + ROI-align classifier, 2D boxes"

    @staticmethod
    def presets() -> dict[str, CenterNet2Config]:
        return centernet2_presets()

    @staticmethod
    def build(cfg: CenterNet2Config, taxonomy: Taxonomy, class_stats: ClassStats | None = None) -> CenterNet2:
        return CenterNet2(cfg, taxonomy)

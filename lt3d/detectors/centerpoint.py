"""CenterPoint (Yin et al., CVPR 2021) on pillars, with LT3D's group-free head and hierarchy.

Pipeline: points -> pillar encoder + SECOND-FPN (``models.backbone``) -> centre heatmaps and box
codes (``models.center_head``) -> peaks -> boxes, NMS within each class (``lt3d.bev_iou``).
Training: Gaussian focal loss on the heatmaps (CornerNet radius, min 2 cells) plus
``reg_weight`` (lambda = 0.25) x L1 on the box code at each GT centre (velocity terms x
``velocity_weight``: the published 0.2 for ``full``; 1.0 for the short CPU schedules).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lt3d.detectors.base import ClassStats, local_count
from lt3d.detectors.config import AugmentConfig, LidarDetectorConfig, TrainConfig, cpu_presets
from lt3d.detectors.hierarchy import LabelSpace, combine_scores
from lt3d.detectors.models.backbone import BackboneConfig, BEVEncoder
from lt3d.detectors.models.center_head import CenterHead
from lt3d.detectors.ops.coders import CenterCoder
from lt3d.detectors.ops.heatmap import draw_gaussian, gaussian_radius
from lt3d.detectors.ops.losses import gaussian_focal_loss, weighted_l1
from lt3d.detectors.ops.peaks import is_peak
from lt3d.detectors.ops.pillars import PillarGrid
from lt3d.detectors.ops.postprocess import finalize
from lt3d.detectors.plugin import LidarPlugin
from lt3d.detectors.types import Detections
from lt3d.tables.schema import TableKind
from lt3d.taxonomy import Taxonomy

HEAD_KINDS = ("group-free", "multi-group")
# CenterPoint's multi-group task heads (similar-size classes share a head); for the 18 LT3D classes
# the 10-class groups are extended with the new classes by size.
MULTI_GROUPS = {
    "nuscenes": [
        ["car"],
        ["truck", "construction_vehicle"],
        ["bus", "trailer"],
        ["barrier"],
        ["motorcycle", "bicycle"],
        ["pedestrian", "traffic_cone"],
    ],
    "nuscenes-lt3d": [
        ["car"],
        ["truck", "construction_vehicle", "emergency_vehicle"],
        ["bus", "trailer"],
        ["barrier"],
        ["motorcycle", "bicycle"],
        ["adult", "child", "police_officer", "construction_worker", "stroller", "personal_mobility", "traffic_cone"],
        ["pushable_pullable", "debris"],
    ],
}
BOX_CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)  # then the two velocity terms


@dataclass(frozen=True)
class CenterPointConfig(LidarDetectorConfig):
    """CenterPoint sizes and options (the shared fields: ``LidarDetectorConfig``).

    Attributes:
        head: ``group-free`` (LT3D: one shared head, one classifier per output) or
            ``multi-group`` (CenterPoint's task groups).
        head_channels: channels of each task head's shared conv.
        branch_convs: 3x3 convs per head branch before its 1x1 output.
        reg_weight: lambda on the box-code L1 loss.
        velocity_gate_mps: 0 (default): CenterPoint's plain velocity regression. > 0: a
            moving/static classifier at each centre (moving: GT speed above this, m/s; binary
            cross-entropy), the velocity L1 over moving objects only, and a decoded velocity of 0
            where the classifier says static. Under L1 alone, a head that cannot yet tell moving
            from static objects (about half of them are static) sits at the median, zero.
        test_flip: at inference, LT3D's double-flip test-time augmentation: the head also runs on
            the cloud mirrored across x, across y and across both; each output map is mirrored
            back (cell offsets, sin/cos of the yaw and the velocity components with it) and the
            four heatmaps (as probabilities) and box codes are averaged before decoding. Needs a
            grid symmetric about the sensor. 4x the inference cost.
        velocity_weight: weight of the two velocity terms inside the box-code L1 (the published
            CenterPoint: 0.2). The CPU presets' 420-step schedules use 1.0: at 0.2 the velocity
            head had not left zero by the end of training.
    """

    head: str = "group-free"
    head_channels: int = 64
    branch_convs: int = 0
    reg_weight: float = 0.25
    velocity_weight: float = 0.2
    velocity_gate_mps: float = 0.0
    test_flip: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.velocity_gate_mps < float("inf"):
            raise ValueError(f"velocity_gate_mps must be a finite speed >= 0 m/s, got {self.velocity_gate_mps}")


def centerpoint_presets() -> dict[str, CenterPointConfig]:
    """``tiny``: 0.4 m pillars, a light SECOND, 3 sweeps, minutes on 2 CPU cores; ``small``: wider
    and longer, about an hour on 2 cores; ``full``: the published nuScenes pillar config (0.2 m,
    64/128/256 with 3/5/5 layers, a 512-filter group-free head, 10 sweeps, 20 epochs).
    """
    cpu = cpu_presets()
    tiny = CenterPointConfig(
        grid=PillarGrid(pillar_m=0.4),
        backbone=cpu["tiny"][0],
        head_channels=64,
        branch_convs=0,
        velocity_weight=1.0,
        train=cpu["tiny"][1],
    )
    small = replace(tiny, backbone=cpu["small"][0], head_channels=96, train=cpu["small"][1])
    full = CenterPointConfig(
        grid=PillarGrid(pillar_m=0.2),
        backbone=BackboneConfig(
            pillar_channels=64,
            channels=(64, 128, 256),
            layers=(3, 5, 5),
            neck_channels=128,
            out_stride=4,
            lag_scale=10.0,
        ),
        head_channels=512,
        branch_convs=1,
        train=TrainConfig(
            epochs=20,
            batch_size=4,
            lr=1e-3,
            cbgs=True,
            cbgs_off_last=5,
            nsweeps=10,
            augment=AugmentConfig(paste_per_class=(2, 4, 6)),
        ),
    )
    return {"tiny": tiny, "small": small, "full": full}


def task_groups(space: LabelSpace, taxonomy: Taxonomy, kind: str) -> list[list[int]]:
    """Output indices per task head: one group (group-free), or size groups (multi-group), the
    coarse and ``object`` outputs forming one more group.
    """
    if kind not in HEAD_KINDS:
        raise ValueError(f"head must be one of {HEAD_KINDS}, got {kind!r}")
    if kind == "group-free":
        return [list(range(len(space.names)))]
    named = MULTI_GROUPS.get(taxonomy.name)
    if named is None or sorted(c for g in named for c in g) != sorted(taxonomy.classes):
        named = [list(taxonomy.members(coarse)) for coarse in taxonomy.coarse_classes]
    groups = [[taxonomy.index(c) for c in g] for g in named]
    if space.hierarchical:
        groups.append(list(range(space.num_fine, len(space.names))))
    return groups


@dataclass(frozen=True)
class CenterTargets:
    """Heatmap and box-code targets of one frame (numpy, in the data-loader workers).

    Returns ``heatmap`` (K,H,W) float32, ``ind`` (max_objects,) int64 flat cell index, ``group``
    (max_objects,) int64 task group of each object, ``code`` (max_objects,10) float32,
    ``code_weight`` (max_objects,10) float32 (0 for padding and unknown velocity; with
    ``velocity_gate_mps`` > 0 also for the velocity of static objects), and with the gate
    ``moving`` (max_objects,) float32 (1: GT speed above the gate) and ``moving_weight``
    (max_objects,) float32 (1 for real objects of known velocity).
    """

    coder: CenterCoder
    size_hw: tuple[int, int]
    class_targets: np.ndarray  # (num_fine, T) output indices per fine class
    class_group: np.ndarray  # (num_fine,) task group of each fine class
    num_outputs: int
    max_objects: int = 500
    min_radius: int = 2
    min_overlap: float = 0.1
    velocity_weight: float = 0.2
    velocity_gate_mps: float = 0.0

    def __call__(self, boxes: np.ndarray, labels: np.ndarray) -> dict[str, np.ndarray]:
        h, w = self.size_hw
        heatmap = np.zeros((self.num_outputs, h, w), dtype=np.float32)
        ind = np.zeros(self.max_objects, dtype=np.int64)
        group = np.zeros(self.max_objects, dtype=np.int64)
        code = np.zeros((self.max_objects, 10), dtype=np.float32)
        weight = np.zeros((self.max_objects, 10), dtype=np.float32)
        cells = self.coder.cells(boxes)
        inside = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        boxes, labels, cells = (
            boxes[inside][: self.max_objects],
            labels[inside][: self.max_objects],
            cells[inside][: self.max_objects],
        )
        radius = np.maximum(
            self.min_radius,
            gaussian_radius(boxes[:, 3] / self.coder.cell_m, boxes[:, 4] / self.coder.cell_m, self.min_overlap).astype(
                np.int64
            ),
        )
        for label, (ix, iy), r in zip(labels, cells, radius):
            for out in self.class_targets[label]:
                draw_gaussian(heatmap[out], int(ix), int(iy), int(r))
        n = len(boxes)
        ind[:n] = cells[:, 1] * w + cells[:, 0]
        group[:n] = self.class_group[labels]
        code[:n] = np.nan_to_num(self.coder.encode(boxes, cells))
        weight[:n] = BOX_CODE_WEIGHTS + (self.velocity_weight,) * 2
        known = np.isfinite(boxes[:, 7:9]).all(axis=1)
        weight[:n, 8:] *= known[:, None]
        out = {"heatmap": heatmap, "ind": ind, "group": group, "code": code, "code_weight": weight}
        if self.velocity_gate_mps > 0:
            moving = np.zeros(self.max_objects, dtype=np.float32)
            moving_weight = np.zeros(self.max_objects, dtype=np.float32)
            moving[:n] = known & (np.hypot(*np.nan_to_num(boxes[:, 7:9]).T) > self.velocity_gate_mps)
            moving_weight[:n] = known
            weight[:n, 8:] *= moving[:n, None]  # the regression learns the speed of moving objects only
            out.update(moving=moving, moving_weight=moving_weight)
        return out


def box_code_at_targets(
    out: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], key: str = "box"
) -> torch.Tensor:
    """(B, max_objects, C) the head's ``key`` map (``box``: the 10 box-code channels; ``motion``:
    the moving logit) at each target object's centre cell and task group: what the regression
    loss compares with ``targets["code"]`` (velocity in [..., 8:10]).
    """
    b, g, c, h, w = out[key].shape
    box = out[key].view(b, g, c, h * w)
    rows = torch.arange(b, device=box.device)[:, None].expand_as(targets["ind"])
    return box[rows, targets["group"], :, targets["ind"]]


class CenterPoint(nn.Module):
    """Pillar CenterPoint. See the module docstring; the engine contract is in ``lt3d.detectors.base``."""

    def __init__(self, cfg: CenterPointConfig, taxonomy: Taxonomy):
        super().__init__()
        self.cfg = cfg
        self.grid = cfg.grid
        self.space = LabelSpace.build(taxonomy, cfg.hierarchy)
        groups = task_groups(self.space, taxonomy, cfg.head)
        self.encoder = BEVEncoder(cfg.grid, cfg.backbone)
        self.head = CenterHead(
            cfg.backbone.out_channels, cfg.head_channels, groups, cfg.branch_convs, motion=cfg.velocity_gate_mps > 0
        )
        nx, ny = cfg.grid.size_xy
        stride = cfg.backbone.out_stride
        self.size_hw = (ny // stride, nx // stride)
        self.coder = CenterCoder((cfg.grid.range_m[0], cfg.grid.range_m[1]), cfg.grid.pillar_m * stride)
        class_group = np.array(
            [next(g for g, members in enumerate(groups) if c in members) for c in range(self.space.num_fine)],
            dtype=np.int64,
        )
        self.targets = CenterTargets(
            self.coder,
            self.size_hw,
            self.space.targets,
            class_group,
            len(self.space.names),
            max_objects=cfg.max_boxes,
            velocity_weight=cfg.velocity_weight,
            velocity_gate_mps=cfg.velocity_gate_mps,
        )

    def forward(self, points: torch.Tensor, batch_index: torch.Tensor, batch_size: int) -> dict[str, torch.Tensor]:
        if self.cfg.test_flip and not self.training:
            return self._double_flip(points, batch_index, batch_size)
        result: dict[str, torch.Tensor] = self.head(self.encoder(points, batch_index, batch_size))
        return result

    def _double_flip(self, points: torch.Tensor, batch_index: torch.Tensor, batch_size: int) -> dict[str, torch.Tensor]:
        """``forward`` averaged over the identity and the three mirrored clouds (``test_flip``)."""
        x0, y0, _, x1, y1, _ = self.grid.range_m
        if x0 != -x1 or y0 != -y1:
            raise ValueError(f"test_flip needs a grid symmetric about the sensor, got range {self.grid.range_m}")
        flips = ((False, False), (True, False), (False, True), (True, True))  # (mirror y, mirror x)
        views = []
        for flip_y, flip_x in flips:
            view = points.clone()
            if flip_y:
                view[:, 1] = -view[:, 1]
            if flip_x:
                view[:, 0] = -view[:, 0]
            views.append(view)
        index = torch.cat([batch_index + k * batch_size for k in range(len(flips))])
        out = self.head(self.encoder(torch.cat(views), index, len(flips) * batch_size))
        # torch's stub leaves Tensor.unflatten untyped.
        motion = (
            torch.sigmoid(out["motion"]).unflatten(0, (len(flips), batch_size))  # type: ignore[no-untyped-call]
            if "motion" in out
            else None
        )
        prob = torch.sigmoid(out["heatmap"]).unflatten(0, (len(flips), batch_size))  # type: ignore[no-untyped-call]
        box = out["box"].unflatten(0, (len(flips), batch_size))  # (4, B, G, 10, H, W): code on dim 2 of b
        probs: list[torch.Tensor] = []
        boxes: list[torch.Tensor] = []
        motions: list[torch.Tensor | None] = []
        for k, (flip_y, flip_x) in enumerate(flips):
            p, b = prob[k], box[k].clone()
            m = motion[k] if motion is not None else None
            # A mirrored cell's sub-cell offset is 1 - offset; mirroring across x negates sin(yaw)
            # and vy, across y cos(yaw) and vx (yaw -> pi - yaw).
            if flip_y:
                p, b = p.flip(-2), b.flip(-2)
                m = m.flip(-2) if m is not None else None
                b[:, :, 1] = 1 - b[:, :, 1]
                b[:, :, 6], b[:, :, 9] = -b[:, :, 6], -b[:, :, 9]
            if flip_x:
                p, b = p.flip(-1), b.flip(-1)
                m = m.flip(-1) if m is not None else None
                b[:, :, 0] = 1 - b[:, :, 0]
                b[:, :, 7], b[:, :, 8] = -b[:, :, 7], -b[:, :, 8]
            probs.append(p)
            boxes.append(b)
            motions.append(m)
        mean_prob = torch.stack(probs).mean(0).clamp(1e-6, 1 - 1e-6)
        merged = {"heatmap": torch.logit(mean_prob), "box": torch.stack(boxes).mean(0)}
        if motion is not None:
            moving = [m for m in motions if m is not None]  # every flip has one when the model has motion
            merged["motion"] = torch.logit(torch.stack(moving).mean(0).clamp(1e-6, 1 - 1e-6))
        return merged

    def loss(
        self,
        out: dict[str, torch.Tensor],
        targets: dict[str, torch.Tensor],
        count_mean: Callable[[torch.Tensor], torch.Tensor] = local_count,
    ) -> dict[str, torch.Tensor]:
        num_objects = count_mean((targets["code_weight"][..., 0] > 0).sum().to(out["heatmap"].dtype)).clamp(min=1.0)
        heatmap = gaussian_focal_loss(out["heatmap"], targets["heatmap"]) / num_objects
        pred = box_code_at_targets(out, targets)
        reg = weighted_l1(pred, targets["code"], targets["code_weight"]) / num_objects
        losses = {"loss": heatmap + self.cfg.reg_weight * reg, "heatmap": heatmap, "box": reg}
        if "motion" in out:
            logit = box_code_at_targets(out, targets, "motion")[..., 0]
            motion = (
                F.binary_cross_entropy_with_logits(logit, targets["moving"], reduction="none")
                * targets["moving_weight"]
            ).sum() / num_objects
            losses["loss"] = losses["loss"] + motion
            losses["motion"] = motion
        return losses

    @torch.no_grad()
    def detect(self, out: dict[str, torch.Tensor]) -> list[Detections]:
        cfg = self.cfg
        scores = combine_scores(torch.sigmoid(out["heatmap"]), self.space, cfg.inference_variant)
        scores = scores * is_peak(scores)
        b, k, h, w = scores.shape
        top_scores, top_idx = scores.view(b, -1).topk(min(cfg.max_candidates, k * h * w), dim=1)
        labels, cell = top_idx // (h * w), top_idx % (h * w)
        group = self.head.group_of[labels]
        box = out["box"].view(b, out["box"].shape[1], 10, h * w)
        rows = torch.arange(b, device=box.device)[:, None].expand_as(cell)
        codes = box[rows, group, :, cell]
        if "motion" in out:  # the classifier's static centres get velocity 0
            moving = out["motion"].view(b, out["motion"].shape[1], h * w)[rows, group, cell] > 0
            codes = torch.cat([codes[..., :8], codes[..., 8:10] * moving[..., None]], dim=-1)
        boxes = self.coder.decode(codes, cell % w, cell // w)
        results = []
        for i in range(b):
            keep = top_scores[i] >= cfg.score_threshold
            results.append(
                finalize(
                    boxes[i][keep].cpu().numpy(),
                    top_scores[i][keep].cpu().numpy(),
                    labels[i][keep].cpu().numpy(),
                    cfg.grid,
                    cfg.nms_iou,
                    cfg.max_boxes,
                )
            )
        return results


class CenterPointPlugin(LidarPlugin):
    """Registry entry for CenterPoint."""

    name = "centerpoint"
    output_kind = TableKind.BOXES3D
    config_cls = CenterPointConfig
    description = "CenterPoint on pillars: centre heatmaps, group-free or multi-group head, hierarchy option"

    @staticmethod
    def presets() -> dict[str, CenterPointConfig]:
        return centerpoint_presets()

    @staticmethod
    def build(cfg: CenterPointConfig, taxonomy: Taxonomy, class_stats: ClassStats | None = None) -> CenterPoint:
        return CenterPoint(cfg, taxonomy)

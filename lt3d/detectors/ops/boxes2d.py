"""Axis-aligned 2D box ops in torch: IoU, GIoU loss, NMS within each class, ROI align.

Boxes are (..., 4) x1, y1, x2, y2 in pixels (a pixel spans [i, i+1); a feature cell of stride s
at (row r, column c) is centred at ((c + 0.5) s, (r + 0.5) s)).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def box_area(b: torch.Tensor) -> torch.Tensor:
    return (b[..., 2] - b[..., 0]).clamp(min=0) * (b[..., 3] - b[..., 1]).clamp(min=0)


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N,4), (M,4) -> (N,M) IoU."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(dim=2)
    return inter / (box_area(a)[:, None] + box_area(b)[None, :] - inter).clamp(min=1e-9)


def giou_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(N,4), (N,4) -> (N,) 1 - GIoU of paired boxes."""
    lt = torch.maximum(pred[:, :2], target[:, :2])
    rb = torch.minimum(pred[:, 2:], target[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(dim=1)
    union = (box_area(pred) + box_area(target) - inter).clamp(min=1e-9)
    hull = (
        (torch.maximum(pred[:, 2:], target[:, 2:]) - torch.minimum(pred[:, :2], target[:, :2])).clamp(min=0).prod(dim=1)
    )
    return 1 - (inter / union - (hull - union) / hull.clamp(min=1e-9))


def clip_boxes(boxes: torch.Tensor, width: float, height: float) -> torch.Tensor:
    """(N,4) x1,y1,x2,y2 boxes clamped into the [0, width] x [0, height] image."""
    return torch.minimum(boxes.clamp(min=0), boxes.new_tensor([width, height, width, height]))


def _apart_by_label(boxes: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Boxes offset by label so far apart that boxes of different labels never overlap: one IoU
    pass then separates the classes.
    """
    span = (boxes.max() - boxes.min()).abs() + 1.0
    return boxes + (labels.to(boxes.dtype) * span * 2)[:, None]


def nms_2d(boxes: torch.Tensor, scores: torch.Tensor, labels: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy NMS within each label (boxes of different labels never suppress each other).

    Returns kept indices in descending score order, on the boxes' device. The classes are
    separated by offsetting each label's boxes far apart, so one pass handles them all. The IoU
    matrix is computed on the boxes' device and copied to the host once: the greedy pass then
    costs no device synchronisation per box (on CUDA each ``suppressed[i]`` test would be one).
    """
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    shifted = _apart_by_label(boxes, labels)
    order = torch.argsort(scores, descending=True, stable=True)
    over = (box_iou(shifted[order], shifted[order]) > iou_threshold).cpu().numpy()
    suppressed = np.zeros(len(order), dtype=bool)
    keep = []
    for i in range(len(order)):  # at most a few hundred candidates per image
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= over[i]
    return order[torch.tensor(keep, dtype=torch.long, device=boxes.device)]


def soft_nms_2d(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    labels: torch.Tensor,
    sigma: float,
    score_threshold: float,
    max_keep: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaussian Soft-NMS within each label (Bodla et al., 2017).

    Greedily takes the highest-scoring remaining box and multiplies the score of every remaining
    box of its label by exp(-IoU^2 / sigma) instead of removing the overlapping ones, so an
    occluded object beside a detected one keeps a lower score rather than vanishing (rows of parked
    cars, barriers). Boxes whose decayed score falls below ``score_threshold`` are dropped.

    Returns (kept indices, their decayed scores), in descending decayed-score order: each pick
    outscores every box left and those only decay, so stopping after ``max_keep`` picks gives the
    first ``max_keep`` of the full result (and bounds the work by max_keep x N, not N^2).
    """
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device), scores.new_zeros(0)
    shifted = _apart_by_label(boxes, labels)
    current = scores.clone()
    alive = current >= score_threshold
    keep: list[int] = []
    kept_scores: list[torch.Tensor] = []
    while bool(alive.any()) and (max_keep is None or len(keep) < max_keep):
        i = int(torch.where(alive, current, current.new_tensor(-1.0)).argmax())
        keep.append(i)
        kept_scores.append(current[i].clone())
        alive[i] = False
        decay = torch.exp(-(box_iou(shifted[i : i + 1], shifted)[0] ** 2) / sigma)
        current = torch.where(alive, current * decay, current)
        alive &= current >= score_threshold
    return torch.tensor(keep, dtype=torch.long, device=boxes.device), torch.stack(kept_scores)


def roi_align(
    feature: torch.Tensor,
    rois: torch.Tensor,
    roi_batch: torch.Tensor,
    stride: int,
    output_size: int = 7,
    sampling_ratio: int = 2,
) -> torch.Tensor:
    """ROI align (the "aligned" variant) with ``grid_sample``.

    Args:
        feature: (B,C,H,W) one FPN level.
        rois: (R,4) boxes in image pixels.
        roi_batch: (R,) each box's image in the batch.
        stride: the level's stride.
        output_size: bins per side of the output.
        sampling_ratio: bilinear samples per bin and axis.

    Returns:
        (R, C, output_size, output_size): each bin the mean of ``sampling_ratio``^2 bilinear samples
        at regularly spaced points inside it, with the half-cell offset of torchvision's
        ``roi_align(aligned=True)``; neighbours outside the map count as zero (grid_sample's
        padding; torchvision instead clamps samples within one cell of the border).
    """
    b, c, h, w = feature.shape
    r = len(rois)
    if r == 0:
        return feature.new_zeros((0, c, output_size, output_size))
    n = output_size * sampling_ratio
    # Sample points in feature-cell coordinates (cell centres at integers).
    frac = (torch.arange(n, device=feature.device, dtype=feature.dtype) + 0.5) / n
    x = rois[:, 0:1] / stride - 0.5 + frac[None] * ((rois[:, 2:3] - rois[:, 0:1]) / stride)
    y = rois[:, 1:2] / stride - 0.5 + frac[None] * ((rois[:, 3:4] - rois[:, 1:2]) / stride)
    # grid_sample (align_corners=False) puts cell centre j at ((j + 0.5) / W) * 2 - 1.
    gx = (x + 0.5) / w * 2 - 1
    gy = (y + 0.5) / h * 2 - 1
    grid = torch.stack([gx[:, None, :].expand(r, n, n), gy[:, :, None].expand(r, n, n)], dim=-1)  # (R,n,n,2)
    grid = grid.to(feature.dtype)  # under autocast the features may be bf16/fp16 and the boxes float32
    out = feature.new_zeros((r, c, n, n))
    for i in torch.unique(roi_batch).tolist():
        sel = torch.nonzero(roi_batch == i).squeeze(1)
        g = grid[sel].reshape(1, len(sel) * n, n, 2)
        sampled = F.grid_sample(feature[i : i + 1], g, mode="bilinear", padding_mode="zeros", align_corners=False)
        out[sel] = sampled.view(c, len(sel), n, n).permute(1, 0, 2, 3).to(out.dtype)  # autocast: grid_sample is fp32
    # One sample per bin is its own mean; avg_pool2d(kernel 1) would only copy it (2.5% of a step).
    return out if sampling_ratio == 1 else F.avg_pool2d(out, sampling_ratio)

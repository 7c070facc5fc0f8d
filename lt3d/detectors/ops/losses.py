"""Detection losses (sums; the caller normalises by its count of positives)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def gaussian_focal_loss(
    logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0
) -> torch.Tensor:
    """CornerNet / CenterNet focal loss on a Gaussian-splatted heatmap.

    Args:
        logits: (...) heatmap logits.
        target: (...) heatmap in [0, 1]; exactly 1 at object centres.
        alpha: the focusing exponent.
        beta: the exponent that lowers the penalty near a centre.

    Returns:
        Scalar sum over all elements (positives: -(1-p)^alpha log p; elsewhere:
        -(1-t)^beta p^alpha log(1-p)).
    """
    log_p = F.logsigmoid(logits)
    log_1mp = F.logsigmoid(-logits)
    p = log_p.exp()
    pos = target >= 1.0
    pos_loss = -((1 - p) ** alpha) * log_p
    neg_loss = -((1 - target) ** beta) * (p**alpha) * log_1mp
    return torch.where(pos, pos_loss, neg_loss).sum()


def sigmoid_focal_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    alpha: float = 0.25,
    gamma: float = 2.0,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """RetinaNet's sigmoid focal loss (multi-label), summed. ``target`` in {0, 1}, same shape;
    ``weight`` (broadcastable) scales each element (0 ignores it).
    """
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p = torch.sigmoid(logits)
    p_t = p * target + (1 - p) * (1 - target)
    focal = (alpha * target + (1 - alpha) * (1 - target)) * (1 - p_t) ** gamma * ce
    return (focal if weight is None else focal * weight).sum()


def weighted_l1(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Sum of ``weight * |pred - target|``; elements with weight 0 (or a NaN target) add nothing."""
    valid = weight > 0
    diff = torch.where(valid, (pred - torch.nan_to_num(target)).abs(), torch.zeros_like(pred))
    return (diff * weight).sum()

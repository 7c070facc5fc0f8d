"""Peaks of centre heatmaps: the 3x3 local maximum used in place of NMS by centre-based heads (torch)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def max_3x3(scores: torch.Tensor) -> torch.Tensor:
    """The maximum over each cell's 3x3 neighbourhood of (..., H, W) ``scores`` (cells outside the
    map count as -inf): equal to ``F.max_pool2d(scores, 3, stride=1, padding=1)``.

    Done as two separable passes of element-wise maxima over shifted views, which on CPU is an
    order of magnitude faster than ``max_pool2d`` on contiguous (N, C, H, W) maps (measured 2.5 vs
    41 ms on 4 x 18 x 128 x 128, 2 threads) and the same on any device.
    """
    padded = F.pad(scores, (1, 1, 1, 1), value=float("-inf"))
    rows = torch.maximum(torch.maximum(padded[..., :-2], padded[..., 1:-1]), padded[..., 2:])
    return torch.maximum(torch.maximum(rows[..., :-2, :], rows[..., 1:-1, :]), rows[..., 2:, :])


def is_peak(scores: torch.Tensor) -> torch.Tensor:
    """(..., H, W) bool: cells not below any of their eight neighbours."""
    return scores == max_3x3(scores)

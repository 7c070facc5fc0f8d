"""PointPillars' anchor head: per cell, per class, anchors at two rotations; 1x1 convs predict
classification logits (every output for every anchor), box residuals and a 2-bin direction.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from lt3d.detectors.models.init import init_bias

ANCHOR_PRIOR = 0.01  # RetinaNet's classification bias prior
ROTATIONS = (0.0, math.pi / 2)


def make_anchors(
    size_hw: tuple[int, int], origin_xy: tuple[float, float], cell_m: float, mean_lwh: np.ndarray, mean_z: np.ndarray
) -> np.ndarray:
    """(H * W * C * R, 7) anchors x, y, z, l, w, h, yaw in (iy, ix, class, rotation) order.

    Centres sit at the output cells' centres; class c's anchors have its mean training size and
    centre height.
    """
    h, w = size_hw
    num_classes = len(mean_lwh)
    ys = origin_xy[1] + (np.arange(h) + 0.5) * cell_m
    xs = origin_xy[0] + (np.arange(w) + 0.5) * cell_m
    grid = np.zeros((h, w, num_classes, len(ROTATIONS), 7), dtype=np.float32)
    grid[..., 0] = xs[None, :, None, None]
    grid[..., 1] = ys[:, None, None, None]
    grid[..., 2] = np.asarray(mean_z)[None, None, :, None]
    grid[..., 3:6] = np.asarray(mean_lwh)[None, None, :, None, :]
    grid[..., 6] = np.asarray(ROTATIONS)[None, None, None, :]
    return grid.reshape(-1, 7)


class AnchorHead(nn.Module):
    """Outputs ``cls`` (B, N, T) logits, ``box`` (B, N, 9) residuals and ``dir`` (B, N, 2) logits
    for the N = H * W * A anchors (A = classes x rotations per cell), in ``make_anchors`` order.

    Each anchor classifies its own class only: T = 1 (fine) or, with the hierarchy, 3 (its fine
    class, that class's coarse class, ``object``). Per-class anchors with per-class scores keep the
    head cheap on CPU (an all-classes classifier on every anchor is 22x the logits).
    """

    def __init__(self, c_in: int, anchors_per_cell: int, num_outputs: int):
        super().__init__()
        self.a, self.k = anchors_per_cell, num_outputs
        self.cls = nn.Conv2d(c_in, anchors_per_cell * num_outputs, 1)
        self.box = nn.Conv2d(c_in, anchors_per_cell * 9, 1)
        self.dir = nn.Conv2d(c_in, anchors_per_cell * 2, 1)
        init_bias(self.cls, -math.log((1 - ANCHOR_PRIOR) / ANCHOR_PRIOR))
        nn.init.normal_(self.box.weight, std=0.01)
        init_bias(self.box, 0.0)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        b, _, h, w = x.shape

        def flat(t: torch.Tensor, n: int) -> torch.Tensor:  # (B, A*n, H, W) -> (B, H*W*A, n)
            return t.view(b, self.a, n, h, w).permute(0, 3, 4, 1, 2).reshape(b, h * w * self.a, n)

        return {"cls": flat(self.cls(x), self.k), "box": flat(self.box(x), 9), "dir": flat(self.dir(x), 2)}

"""Feature-pyramid levels: their feature-map shapes, and assignment by object size (FCOS /
CenterNet2 style size ranges).
"""

from __future__ import annotations

import numpy as np


def assign_levels(sizes: np.ndarray, ranges: tuple[tuple[float, float], ...]) -> np.ndarray:
    """(N,) object sizes (pixels) -> (N,) level index whose range holds them (clamped)."""
    highs = np.array([hi for _, hi in ranges])
    return np.minimum(np.searchsorted(highs, sizes, side="right"), len(ranges) - 1)


def level_shape(h: int, w: int, stride: int) -> tuple[int, int]:
    """(rows, cols) of the feature map at ``stride`` for an ``h`` x ``w`` image: the stem and every
    stage of ``models.resnet`` round up (3x3 convs, padding 1, stride 2).
    """
    for _ in range(int(np.log2(stride))):
        h, w = (h + 1) // 2, (w + 1) // 2
    return h, w

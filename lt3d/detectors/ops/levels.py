"""Feature-pyramid level assignment by object size (FCOS / CenterNet2 style size ranges)."""

from __future__ import annotations

import numpy as np


def assign_levels(sizes: np.ndarray, ranges: tuple[tuple[float, float], ...]) -> np.ndarray:
    """(N,) object sizes (pixels) -> (N,) level index whose range holds them (clamped)."""
    highs = np.array([hi for _, hi in ranges])
    return np.minimum(np.searchsorted(highs, sizes, side="right"), len(ranges) - 1)

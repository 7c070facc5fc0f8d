"""Gaussian heatmap targets for centre-based heads (numpy, run in the data loader)."""

from __future__ import annotations

import numpy as np


def gaussian_radius(height: np.ndarray, width: np.ndarray, min_overlap: float = 0.1) -> np.ndarray:
    """CornerNet's radius (in cells) within which a corner shift keeps IoU >= ``min_overlap`` with
    a box of ``height`` x ``width`` cells: the smallest root of its three quadratic cases.
    """
    h, w = np.asarray(height, dtype=np.float64), np.asarray(width, dtype=np.float64)
    b1 = h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + np.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + np.sqrt(b2**2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + np.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return np.minimum(np.minimum(r1, r2), r3)


def draw_gaussian(heatmap: np.ndarray, cx: int, cy: int, radius: int) -> None:
    """Splat ``exp(-d^2 / (2 sigma^2))``, sigma = (2 radius + 1) / 6, at cell (cx, cy) of an (H, W)
    heatmap in place, keeping the element-wise maximum with what is there (1 at the centre).
    """
    h, w = heatmap.shape
    sigma = (2 * radius + 1) / 6
    x0, x1 = max(0, cx - radius), min(w, cx + radius + 1)
    y0, y1 = max(0, cy - radius), min(h, cy + radius + 1)
    if x0 >= x1 or y0 >= y1:
        return
    ys, xs = np.ogrid[y0 - cy : y1 - cy, x0 - cx : x1 - cx]
    g = np.exp(-(xs * xs + ys * ys) / (2 * sigma * sigma))
    np.maximum(heatmap[y0:y1, x0:x1], g, out=heatmap[y0:y1, x0:x1])

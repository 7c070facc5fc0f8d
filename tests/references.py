"""Straightforward reference implementations (loops) that tests and benchmarks check the fast
code against; never used by the package."""

from __future__ import annotations

import numpy as np


def brute_roi_align(feature: np.ndarray, roi: np.ndarray, stride: int, size: int, ratio: int) -> np.ndarray:
    """Loops: bin centres of a regular ratio x ratio grid per bin, bilinear with zeros outside."""
    c, h, w = feature.shape

    def at(y, x):
        return feature[:, y, x] if 0 <= y < h and 0 <= x < w else np.zeros(c)

    x1, y1, x2, y2 = roi / stride - 0.5
    bw, bh = (x2 - x1) / size, (y2 - y1) / size
    out = np.zeros((c, size, size))
    for py in range(size):
        for px in range(size):
            acc = np.zeros(c)
            for iy in range(ratio):
                for ix in range(ratio):
                    y = y1 + (py + (iy + 0.5) / ratio) * bh
                    x = x1 + (px + (ix + 0.5) / ratio) * bw
                    y0, x0 = int(np.floor(y)), int(np.floor(x))
                    ly, lx = y - y0, x - x0
                    acc += ((1 - ly) * (1 - lx) * at(y0, x0) + (1 - ly) * lx * at(y0, x0 + 1)
                            + ly * (1 - lx) * at(y0 + 1, x0) + ly * lx * at(y0 + 1, x0 + 1))
            out[:, py, px] = acc / ratio ** 2
    return out

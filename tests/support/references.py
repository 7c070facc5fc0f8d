"""Straightforward reference implementations (loops) that tests and benchmarks check the fast
code against; never used by the package.
"""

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
                    acc += (
                        (1 - ly) * (1 - lx) * at(y0, x0)
                        + (1 - ly) * lx * at(y0, x0 + 1)
                        + ly * (1 - lx) * at(y0 + 1, x0)
                        + ly * lx * at(y0 + 1, x0 + 1)
                    )
            out[:, py, px] = acc / ratio**2
    return out


def brute_soft_nms(
    boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, sigma: float, score_threshold: float
) -> list[tuple[int, float]]:
    """Gaussian Soft-NMS as the paper's pseudo-code, one label at a time, IoU by hand:
    (index, decayed score) pairs sorted by decayed score (descending).
    """

    def iou(a, b):
        iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
        ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
        inter = iw * ih
        union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
        return inter / union if union > 0 else 0.0

    out = []
    for label in sorted(set(labels.tolist())):
        remaining = {int(i): float(scores[i]) for i in np.flatnonzero(labels == label) if scores[i] >= score_threshold}
        while remaining:
            best = max(remaining, key=lambda i: (remaining[i], -i))
            out.append((best, remaining.pop(best)))
            for i in list(remaining):
                remaining[i] *= float(np.exp(-(iou(boxes[best], boxes[i]) ** 2) / sigma))
                if remaining[i] < score_threshold:
                    del remaining[i]
    return sorted(out, key=lambda t: -t[1])

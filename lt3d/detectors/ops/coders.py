"""Box coders: LiDAR-frame boxes <-> the regression targets the heads predict.

A box is (x, y, z, length, width, height, yaw, vx, vy): centre (m), size (m), heading (rad about
+z from +x), BEV velocity (m/s), all in the LiDAR frame. Encoders run on numpy arrays (in the data
loader workers); decoders on torch tensors (on the model's device).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

CENTER_CODE = ("dx", "dy", "z", "log_l", "log_w", "log_h", "sin", "cos", "vx", "vy")


@dataclass(frozen=True)
class CenterCoder:
    """CenterPoint's code relative to a BEV output cell.

    ``(dx, dy)`` is the sub-cell offset of the centre from the cell's lower corner in cells,
    ``z`` metres, sizes as logs, yaw as (sin, cos), velocity in m/s.

    Attributes:
        origin_xy: (x, y) of the output grid's lower corner, metres.
        cell_m: output cell size, metres.
    """

    origin_xy: tuple[float, float]
    cell_m: float

    def cells(self, boxes: np.ndarray) -> np.ndarray:
        """(M,9) boxes -> (M,2) int64 (ix, iy) of the cell holding each centre."""
        result: np.ndarray = np.floor((boxes[:, :2] - np.asarray(self.origin_xy)) / self.cell_m).astype(np.int64)
        return result

    def encode(self, boxes: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """(M,9) boxes and their (M,2) cells -> (M,10) codes (NaN velocity stays NaN)."""
        offset = (boxes[:, :2] - np.asarray(self.origin_xy)) / self.cell_m - cells
        return np.column_stack(
            [offset, boxes[:, 2], np.log(boxes[:, 3:6]), np.sin(boxes[:, 6]), np.cos(boxes[:, 6]), boxes[:, 7:9]]
        ).astype(np.float32)

    def decode(self, codes: torch.Tensor, ix: torch.Tensor, iy: torch.Tensor) -> torch.Tensor:
        """(..., 10) codes at cells (ix, iy) -> (..., 9) boxes."""
        x = (ix.to(codes.dtype) + codes[..., 0]) * self.cell_m + self.origin_xy[0]
        y = (iy.to(codes.dtype) + codes[..., 1]) * self.cell_m + self.origin_xy[1]
        size = codes[..., 3:6].clamp(max=4.0).exp()
        yaw = torch.atan2(codes[..., 6], codes[..., 7])
        return torch.cat([x[..., None], y[..., None], codes[..., 2:3], size, yaw[..., None], codes[..., 8:10]], dim=-1)


@dataclass(frozen=True)
class AnchorResidualCoder:
    """SECOND / PointPillars residuals of a box relative to an anchor (x, y, z, l, w, h, yaw):
    ``(dx, dy) / diagonal, dz / h_a, log(l / l_a), log(w / w_a), log(h / h_a), yaw - yaw_a, vx, vy``.
    The yaw residual is compared through sin(a - b) in the loss, so it is ambiguous by pi; a
    direction classifier resolves that at decoding.
    """

    def encode(self, boxes: np.ndarray, anchors: np.ndarray) -> np.ndarray:
        """(M,9) boxes and (M,7) anchors -> (M,9) residuals."""
        diag = np.hypot(anchors[:, 3], anchors[:, 4])
        return np.column_stack(
            [
                (boxes[:, 0] - anchors[:, 0]) / diag,
                (boxes[:, 1] - anchors[:, 1]) / diag,
                (boxes[:, 2] - anchors[:, 2]) / anchors[:, 5],
                np.log(boxes[:, 3:6] / anchors[:, 3:6]),
                boxes[:, 6] - anchors[:, 6],
                boxes[:, 7:9],
            ]
        ).astype(np.float32)

    def decode(self, codes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
        """(...,9) residuals and (...,7) anchors -> (...,9) boxes (yaw not yet direction-corrected)."""
        diag = torch.hypot(anchors[..., 3], anchors[..., 4])
        x = codes[..., 0] * diag + anchors[..., 0]
        y = codes[..., 1] * diag + anchors[..., 1]
        z = codes[..., 2] * anchors[..., 5] + anchors[..., 2]
        size = codes[..., 3:6].clamp(max=4.0).exp() * anchors[..., 3:6]
        yaw = codes[..., 6] + anchors[..., 6]
        return torch.cat([x[..., None], y[..., None], z[..., None], size, yaw[..., None], codes[..., 7:9]], dim=-1)

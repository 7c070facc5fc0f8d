"""Pillarisation: points to BEV grid cells by a vectorised scatter (no loop over points).

A pillar is one cell of a regular BEV grid over ``range_m``. Instead of gathering a fixed number
of points per pillar (PointPillars' dense (P, N_max, C) tensor), every point keeps its own row and
carries the linear index of its cell; per-pillar statistics (point count, mean) and the
max-pooled learned features are scatters over those indices. This keeps every point and costs
O(points) with no sort.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class PillarGrid:
    """A BEV pillar grid.

    Attributes:
        range_m: (x_min, y_min, z_min, x_max, y_max, z_max) in the LiDAR frame, metres.
        pillar_m: cell size in x and y, metres.
    """

    range_m: tuple[float, float, float, float, float, float] = (-51.2, -51.2, -5.0, 51.2, 51.2, 3.0)
    pillar_m: float = 0.4

    @property
    def size_xy(self) -> tuple[int, int]:
        """(nx, ny): number of cells along x and y."""
        return (
            round((self.range_m[3] - self.range_m[0]) / self.pillar_m),
            round((self.range_m[4] - self.range_m[1]) / self.pillar_m),
        )


@dataclass(frozen=True)
class Pillars:
    """The scatter of one batch of points into pillars.

    Attributes:
        points: (P, 5) kept points x, y, z, intensity, time lag (LiDAR frame).
        cell: (P,) int64 linear cell index ``b * ny * nx + iy * nx + ix`` of each kept point.
        count: (B * ny * nx,) points per cell.
        mean_xyz: (P, 3) mean x, y, z of the points in each point's cell.
        center_xy: (P, 2) x, y of each point's cell centre.
        batch_size: B.
    """

    points: torch.Tensor
    cell: torch.Tensor
    count: torch.Tensor
    mean_xyz: torch.Tensor
    center_xy: torch.Tensor
    batch_size: int


def pillarise(points: torch.Tensor, batch_index: torch.Tensor, batch_size: int, grid: PillarGrid) -> Pillars:
    """Assign points to pillars and compute per-pillar point counts and means.

    Args:
        points: (N, 5) float32 x, y, z (m, LiDAR frame), intensity, time lag (s).
        batch_index: (N,) int64 sample index of each point in the batch.
        batch_size: number of samples B.
        grid: the pillar grid; points outside ``grid.range_m`` (half-open on the upper bound) are dropped.

    Returns:
        ``Pillars`` over the kept points.
    """
    x0, y0, z0, x1, y1, z1 = grid.range_m
    nx, ny = grid.size_xy
    inside = (
        (points[:, 0] >= x0)
        & (points[:, 0] < x1)
        & (points[:, 1] >= y0)
        & (points[:, 1] < y1)
        & (points[:, 2] >= z0)
        & (points[:, 2] < z1)
    )
    pts = points[inside]
    ix = ((pts[:, 0] - x0) / grid.pillar_m).long().clamp_(0, nx - 1)
    iy = ((pts[:, 1] - y0) / grid.pillar_m).long().clamp_(0, ny - 1)
    cell = batch_index[inside] * (nx * ny) + iy * nx + ix
    num_cells = batch_size * nx * ny
    count = torch.zeros(num_cells, dtype=pts.dtype, device=pts.device).index_add_(0, cell, torch.ones_like(pts[:, 0]))
    sums = torch.zeros(num_cells, 3, dtype=pts.dtype, device=pts.device).index_add_(0, cell, pts[:, :3])
    mean_xyz = sums[cell] / count[cell, None]
    center_xy = torch.stack(
        [(ix.to(pts.dtype) + 0.5) * grid.pillar_m + x0, (iy.to(pts.dtype) + 0.5) * grid.pillar_m + y0], dim=1
    )
    return Pillars(pts, cell, count, mean_xyz, center_xy, batch_size)


def pillar_point_features(p: Pillars, lag_scale: float = 1.0) -> torch.Tensor:
    """(P, 10) decorated point features: x, y, z (m), intensity/255, lag (s) x ``lag_scale``,
    offsets to the pillar's mean (3) and to the pillar's centre (2), as PointPillars and
    CenterPoint decorate them.
    """
    pts = p.points
    return torch.cat(
        [pts[:, :3], pts[:, 3:4] / 255.0, pts[:, 4:5] * lag_scale, pts[:, :3] - p.mean_xyz, pts[:, :2] - p.center_xy],
        dim=1,
    )

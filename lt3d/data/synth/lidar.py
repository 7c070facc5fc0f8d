"""A spinning multi-beam LiDAR ray-cast against yaw-rotated boxes and the ground plane (numba)."""

from __future__ import annotations

import numpy as np
from numba import njit

MAX_RANGE_M = 70.0
SURFACE_MARGIN_M = 0.06


def beam_directions(beams: int, azimuth_steps: int) -> np.ndarray:
    """(B*A,3) unit rays in the sensor frame (x forward, y left, z up), beam-major; HDL-32E-like."""
    elevation = np.deg2rad(np.linspace(-30.67, 10.67, beams))
    azimuth = np.linspace(-np.pi, np.pi, azimuth_steps, endpoint=False)
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)


@njit(cache=True, nogil=True)
def cast_kernel(
    origin: np.ndarray,
    dirs: np.ndarray,
    centers: np.ndarray,
    half: np.ndarray,
    yaws: np.ndarray,
    ground_z: float,
    max_range: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit per ray: distance (inf if none), box index (-1 ground/none); and per box the
    number of rays that would hit it were nothing in front (for visibility).
    """
    n_rays = dirs.shape[0]
    n_boxes = centers.shape[0]
    dist = np.full(n_rays, np.inf)
    hit = np.full(n_rays, -2, dtype=np.int64)
    free_hits = np.zeros(n_boxes, dtype=np.int64)
    cos_y = np.cos(yaws)
    sin_y = np.sin(yaws)
    for r in range(n_rays):
        dx, dy, dz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
        best = max_range
        best_box = -2
        if dz < 0:
            t = (ground_z - origin[2]) / dz
            if 0 < t < best:
                best = t
                best_box = -1
        for b in range(n_boxes):
            ox = origin[0] - centers[b, 0]
            oy = origin[1] - centers[b, 1]
            oz = origin[2] - centers[b, 2]
            c, s = cos_y[b], sin_y[b]
            lox, loy = c * ox + s * oy, -s * ox + c * oy
            ldx, ldy = c * dx + s * dy, -s * dx + c * dy
            t0, t1 = 0.0, max_range
            ok = True
            for axis in range(3):
                o = lox if axis == 0 else (loy if axis == 1 else oz)
                d = ldx if axis == 0 else (ldy if axis == 1 else dz)
                h = half[b, axis]
                if abs(d) < 1e-12:
                    if o < -h or o > h:
                        ok = False
                        break
                else:
                    ta = (-h - o) / d
                    tb = (h - o) / d
                    if ta > tb:
                        ta, tb = tb, ta
                    t0 = max(t0, ta)
                    t1 = min(t1, tb)
                    if t0 > t1:
                        ok = False
                        break
            if ok and t0 > 0:
                free_hits[b] += 1
                if t0 < best:
                    best = t0
                    best_box = b
        if best_box > -2:
            dist[r] = best
            hit[r] = best_box
    return dist, hit, free_hits


def cast(
    origin: np.ndarray,
    yaw: float,
    dirs_sensor: np.ndarray,
    centers: np.ndarray,
    lwh: np.ndarray,
    yaws: np.ndarray,
    rng: np.random.Generator,
    range_noise_m: float,
    dropout: float,
    max_range_m: float = MAX_RANGE_M,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One sweep from a level sensor at ``origin`` (global) heading ``yaw``.

    Returns:
        points (P,3) global, hit box (P,) (-1 ground), ray index (P,), free_hits (M,) per box.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    dirs = dirs_sensor @ rot.T
    near = np.linalg.norm(centers[:, :2] - origin[:2], axis=1) < max_range_m + 10 if len(centers) else np.zeros(0, bool)
    idx = np.flatnonzero(near)
    # The surfaces sit SURFACE_MARGIN_M inside the annotated boxes, so that noisy returns still fall
    # inside them (nuScenes boxes enclose their objects' points too).
    half = np.maximum(lwh[idx] / 2 - SURFACE_MARGIN_M, 0.02)
    dist, hit, free_sub = cast_kernel(origin, dirs, centers[idx], half, yaws[idx], 0.0, max_range_m)
    free = np.zeros(len(centers), np.int64)
    free[idx] = free_sub
    valid = np.isfinite(dist) & (rng.random(len(dist)) >= dropout)
    rays = np.flatnonzero(valid)
    d = dist[rays] + rng.normal(0, range_noise_m, len(rays))
    points = origin + dirs[rays] * d[:, None]
    box = np.where(hit[rays] >= 0, idx[np.maximum(hit[rays], 0)], -1)
    return points, box, rays, free


def expected_point_counts(
    origin: np.ndarray,
    centers: np.ndarray,
    lwh: np.ndarray,
    yaws: np.ndarray,
    beams: int,
    azimuth_steps: int,
    dropout: float,
    max_range_m: float = MAX_RANGE_M,
) -> np.ndarray:
    """(M,) LiDAR returns each box would get with nothing in front of it, without casting rays.

    For tables-only worlds (scale benchmarks): the box's azimuth extent seen from ``origin`` over
    the azimuth step, times its elevation extent (clipped to the beams' -30.67..+10.67 deg fan)
    over the beam spacing, times (1 - dropout); 0 beyond ``max_range_m``. No occlusion, so
    counts are those of an unoccluded cast, roughly.
    """
    if len(centers) == 0:
        return np.zeros(0, np.int64)
    rel = centers - origin
    dist = np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 0.5)
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    facing = yaws - bearing
    across = np.abs(lwh[:, 0] * np.sin(facing)) + np.abs(lwh[:, 1] * np.cos(facing))
    n_azimuth = 2 * np.arctan(across / 2 / dist) / (2 * np.pi / azimuth_steps)
    low, high = np.deg2rad(-30.67), np.deg2rad(10.67)
    top = np.clip(np.arctan((rel[:, 2] + lwh[:, 2] / 2) / dist), low, high)
    bottom = np.clip(np.arctan((rel[:, 2] - lwh[:, 2] / 2) / dist), low, high)
    n_elevation = (top - bottom) / ((high - low) / max(beams - 1, 1))
    counts = np.floor(n_azimuth * n_elevation * (1 - dropout)).astype(np.int64)
    return np.where(dist < max_range_m, counts, 0)

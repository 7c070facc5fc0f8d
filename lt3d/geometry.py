"""Box and frame geometry on numpy arrays: quaternions, yaw, corners, point-in-box.

Conventions: quaternions are (w, x, y, z), scalar first. Yaw is the heading of the box's length
axis about +z, counter-clockwise from +x, in (-pi, pi]. Box corners are ordered as the nuScenes
devkit's ``Box.corners``: front face (+l/2) first.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap radians into (-pi, pi]."""
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped <= -np.pi, wrapped + 2 * np.pi, wrapped)


def yaw_to_quat(yaw: np.ndarray) -> np.ndarray:
    """(N,) yaw in radians -> (N,4) quaternions (w, x, y, z) for a rotation about +z."""
    half = np.asarray(yaw, dtype=np.float64) / 2
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)


def quat_to_yaw(quat: np.ndarray) -> np.ndarray:
    """(N,4) quaternions (w, x, y, z) -> (N,) yaw: heading of the rotated +x axis projected on xy."""
    q = np.asarray(quat, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return wrap_angle(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """(N,4) quaternions (w, x, y, z), not necessarily unit -> (N,3,3) rotation matrices."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """(N,3,3) rotation matrices -> (N,4) unit quaternions (w, x, y, z) with w >= 0."""
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(np.asarray(rot, dtype=np.float64).reshape(-1, 3, 3)).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz *= np.where(wxyz[:, :1] < 0, -1.0, 1.0)
    return wxyz.reshape(np.shape(rot)[:-2] + (4,))


def box_corners(center: np.ndarray, lwh: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Corners of yaw-rotated boxes.

    Args:
        center: (N,3) box centres, metres.
        lwh: (N,3) length (along the heading), width, height, metres.
        yaw: (N,) heading about +z, radians.

    Returns:
        (N,8,3) corners. 0-3: the front face (+l/2), 4-7: the back face; 0,1,4,5 on +w/2.
    """
    center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
    lwh = np.asarray(lwh, dtype=np.float64).reshape(-1, 3)
    sx = np.array([1, 1, 1, 1, -1, -1, -1, -1], dtype=np.float64) / 2
    sy = np.array([1, -1, -1, 1, 1, -1, -1, 1], dtype=np.float64) / 2
    sz = np.array([1, 1, -1, -1, 1, 1, -1, -1], dtype=np.float64) / 2
    local = np.stack([lwh[:, :1] * sx, lwh[:, 1:2] * sy, lwh[:, 2:3] * sz], axis=-1)  # (N,8,3)
    c, s = np.cos(yaw).reshape(-1, 1), np.sin(yaw).reshape(-1, 1)
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, local[..., 2]], axis=-1) + center[:, None, :]


def points_in_boxes(points: np.ndarray, center: np.ndarray, lwh: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(P,3) points x N yaw-rotated boxes -> (P,N) bool: point inside (borders included)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
    rel = points[:, None, :] - center[None, :, :]
    c, s = np.cos(yaw)[None, :], np.sin(yaw)[None, :]
    local_x = c * rel[..., 0] + s * rel[..., 1]
    local_y = -s * rel[..., 0] + c * rel[..., 1]
    half = np.asarray(lwh, dtype=np.float64).reshape(-1, 3)[None] / 2
    result: np.ndarray = (
        (np.abs(local_x) <= half[..., 0]) & (np.abs(local_y) <= half[..., 1]) & (np.abs(rel[..., 2]) <= half[..., 2])
    )
    return result


def points_in_boxes_pairs(
    points: np.ndarray, center: np.ndarray, lwh: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The (point, box) pairs of ``points_in_boxes`` without its (P,N) matrix.

    Returns (point_index, box_index), int64, ordered by box and then point. Equal to
    ``np.nonzero(points_in_boxes(...).T)`` reversed, but each box tests only the points of the
    x-strip of its circumscribed circle (the points sorted by x once), so a frame of ~10^5 points
    and ~10^2 boxes costs a few ms instead of a dense matrix.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
    lwh = np.asarray(lwh, dtype=np.float64).reshape(-1, 3)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    by_x = np.argsort(points[:, 0], kind="stable")
    xs = points[by_x, 0]
    # 1e-6 m of slack: the strip must never lose a border point to rounding.
    reach = 0.5 * np.hypot(lwh[:, 0], lwh[:, 1]) + 1e-6
    lo = np.searchsorted(xs, center[:, 0] - reach, side="left")
    hi = np.searchsorted(xs, center[:, 0] + reach, side="right")
    cos, sin = np.cos(yaw), np.sin(yaw)  # vectorised, as ``points_in_boxes`` computes them
    point_parts, box_parts = [], []
    for j in range(len(center)):
        cand = np.sort(by_x[lo[j] : hi[j]])
        # The same arithmetic as ``points_in_boxes`` on these rows, so the two agree bit for bit.
        rel = points[cand] - center[j]
        c, s = cos[j], sin[j]
        inside = (
            (np.abs(c * rel[:, 0] + s * rel[:, 1]) <= lwh[j, 0] / 2)
            & (np.abs(-s * rel[:, 0] + c * rel[:, 1]) <= lwh[j, 1] / 2)
            & (np.abs(rel[:, 2]) <= lwh[j, 2] / 2)
        )
        point_parts.append(cand[inside])
        box_parts.append(np.full(int(inside.sum()), j, dtype=np.int64))
    if not point_parts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(point_parts).astype(np.int64), np.concatenate(box_parts)

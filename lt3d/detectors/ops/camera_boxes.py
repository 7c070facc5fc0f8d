"""3D boxes between an output frame (global / ego, z up) and a camera frame (OpenCV axes).

In the camera frame a box is (x, y, z, l, w, h, theta, vx, vz): its centre, its size, the angle of
its heading in the camera's x-z plane (theta = atan2(h_z, h_x)) and its ground velocity's camera x
and z components. Heading and velocity are ground-plane quantities of the output frame, so the
inverse solves for the ground-plane vector whose camera x-z components are the given ones; the
round trip is exact for any camera pose that is not looking straight down.

Monocular heads regress the *local* (observation) angle alpha = theta - atan2(z, x), which is what
an image patch shows whatever the object's position in the image.
"""

from __future__ import annotations

import numpy as np

from lt3d.geometry import wrap_angle


def _ground_axes_in_camera(cam_to_output: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame images of the output frame's ground axes e_x and e_y: (3,), (3,)."""
    rot = cam_to_output[:3, :3]
    return rot[0], rot[1]  # R^T e_x and R^T e_y are the first two rows of R


def boxes_to_camera(
    center: np.ndarray, lwh: np.ndarray, yaw: np.ndarray, vel: np.ndarray, cam_to_output: np.ndarray
) -> np.ndarray:
    """(M,3) centres, (M,3) sizes, (M,) yaws, (M,2) velocities in the output frame -> (M,9) camera boxes."""
    rot, trans = cam_to_output[:3, :3], cam_to_output[:3, 3]
    c = (np.asarray(center, dtype=np.float64) - trans) @ rot
    heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1) @ rot
    v = np.concatenate([np.asarray(vel, dtype=np.float64), np.zeros((len(vel), 1))], axis=1) @ rot
    theta = np.arctan2(heading[:, 2], heading[:, 0])
    return np.concatenate([c, lwh, theta[:, None], v[:, [0, 2]]], axis=1).astype(np.float32)


def boxes_from_camera(boxes: np.ndarray, cam_to_output: np.ndarray) -> tuple[np.ndarray, ...]:
    """(K,9) camera boxes -> centres (K,3), sizes (K,3), yaws (K,), velocities (K,2) in the output frame."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 9)
    rot, trans = cam_to_output[:3, :3], cam_to_output[:3, 3]
    center = boxes[:, :3] @ rot.T + trans
    a, b = _ground_axes_in_camera(cam_to_output)
    theta = boxes[:, 6]
    s, co = np.sin(theta), np.cos(theta)
    # cos(psi) (s a_x - c a_z) + sin(psi) (s b_x - c b_z) = 0, and h_cam must point along theta.
    psi = np.arctan2(-(s * a[0] - co * a[2]), s * b[0] - co * b[2])
    hx = np.cos(psi) * a[0] + np.sin(psi) * b[0]
    hz = np.cos(psi) * a[2] + np.sin(psi) * b[2]
    psi = np.where(hx * co + hz * s < 0, psi + np.pi, psi)
    m = np.array([[a[0], b[0]], [a[2], b[2]]])
    vel = np.linalg.solve(m, boxes[:, 7:9].T).T if len(boxes) else np.zeros((0, 2))
    return center, boxes[:, 3:6], wrap_angle(psi), vel


def local_yaw(theta: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Alpha = theta - atan2(z, x), wrapped to [-pi, pi)."""
    return wrap_angle(theta - np.arctan2(z, x))


def project_centres(xyz: np.ndarray, intrinsic: np.ndarray) -> np.ndarray:
    """(M,3) camera-frame points -> (M,2) pixels."""
    return np.stack(
        [
            intrinsic[0, 0] * xyz[:, 0] / xyz[:, 2] + intrinsic[0, 2],
            intrinsic[1, 1] * xyz[:, 1] / xyz[:, 2] + intrinsic[1, 2],
        ],
        axis=1,
    )

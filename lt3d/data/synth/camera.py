"""Rendering the synthetic world into a pinhole camera: painter's algorithm over box faces,
near-plane clipping of every face, OpenCV fills, JPEG out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lt3d.geometry import box_corners

# Faces as corner quads (lt3d.geometry.box_corners order): front, back, left (+w), right (-w), top.
SIDE_FACES = ((0, 1, 2, 3), (5, 4, 7, 6), (4, 0, 3, 7), (1, 5, 6, 2))
TOP_FACE = (4, 5, 1, 0)
SKY_BGR = (235, 206, 160)
GROUND_BGR = (105, 105, 100)


def _clip_polygon_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman against z >= near, camera frame (K,3) -> (K',3)."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out)


def _project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    uv = points_cam @ K.T
    result: np.ndarray = uv[:, :2] / uv[:, 2:3]
    return result


def render(
    boxes_center: np.ndarray,
    boxes_lwh: np.ndarray,
    boxes_yaw: np.ndarray,
    looks: list[dict[str, Any]],
    cam2global: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    near: float = 0.2,
    lane_marks: np.ndarray | None = None,
) -> np.ndarray:
    """(H,W,3) uint8 BGR image of boxes on a ground plane under a sky.

    Args:
        boxes_center: (N,3) box centres in the global frame.
        boxes_lwh: (N,3) box sizes.
        boxes_yaw: (N,) box headings.
        looks: per box ``{"body": bgr, "bands": [(lo, hi, bgr), ...]}`` (see appearance.py).
        cam2global: (4,4) OpenCV camera pose.
        K: (3,3) intrinsics.
        width: image width, pixels.
        height: image height, pixels.
        near: the near clipping distance, metres.
        lane_marks: optional (M,2,3) global line segments drawn on the ground.
    """
    image = np.empty((height, width, 3), np.uint8)
    horizon = int(np.clip(K[1, 2], 0, height))
    image[:horizon] = SKY_BGR
    image[horizon:] = GROUND_BGR
    rot, trans = cam2global[:3, :3], cam2global[:3, 3]

    def to_cam(points: np.ndarray) -> np.ndarray:
        cam: np.ndarray = (np.asarray(points) - trans) @ rot
        return cam

    if lane_marks is not None and len(lane_marks):
        for seg in lane_marks:
            cam = to_cam(seg)
            if (cam[:, 2] < near).all():
                continue
            if (cam[:, 2] < near).any():
                a, b = cam
                t = (near - a[2]) / (b[2] - a[2])
                cam = np.array([a, a + t * (b - a)]) if a[2] >= near else np.array([a + t * (b - a), b])
            uv = _project(cam, K)
            if np.abs(uv).max() < 1e5:
                cv2.line(
                    image, tuple(int(v) for v in uv[0]), tuple(int(v) for v in uv[1]), (235, 235, 235), 2, cv2.LINE_AA
                )
    if len(boxes_center) == 0:
        return image
    corners = box_corners(boxes_center, boxes_lwh, boxes_yaw)  # (N,8,3)
    cam_corners = to_cam(corners.reshape(-1, 3)).reshape(-1, 8, 3)
    in_view = cam_corners[..., 2].max(axis=1) > near
    polys = []  # (depth, polygon in camera frame, colour)
    for i in np.flatnonzero(in_view):
        look = looks[i]
        body = np.array(look["body"], dtype=np.float64)
        c = cam_corners[i]
        for fi, face in enumerate(SIDE_FACES):
            quad = c[list(face)]
            shade = 0.75 + 0.25 * (fi % 2)
            polys.append((np.linalg.norm(quad.mean(axis=0)), quad, tuple(body * shade)))
            # Bands: sub-quads between fractions of the height (top edge: corners 0,1; bottom: 3,2).
            top, bottom = quad[[0, 1]], quad[[3, 2]]
            for lo, hi, colour in look["bands"]:
                lo_e, hi_e = bottom + (top - bottom) * lo, bottom + (top - bottom) * hi
                band = np.array([hi_e[0], hi_e[1], lo_e[1], lo_e[0]])
                polys.append((np.linalg.norm(quad.mean(axis=0)) - 1e-3, band, tuple(np.array(colour, float) * shade)))
        top_quad = c[list(TOP_FACE)]
        polys.append((np.linalg.norm(top_quad.mean(axis=0)), top_quad, tuple(np.minimum(body * 1.1, 255))))
    polys.sort(key=lambda p: -p[0])  # far to near
    for _, poly, colour in polys:
        clipped = _clip_polygon_near(poly, near)
        if len(clipped) < 3:
            continue
        uv = _project(clipped, K)
        if np.abs(uv).max() > 1e6:
            continue
        cv2.fillConvexPoly(image, np.round(uv * 4).astype(np.int32), colour, lineType=cv2.LINE_AA, shift=2)
    return image


def write_jpeg(path: Path, image: np.ndarray, quality: int = 85) -> None:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.tobytes())

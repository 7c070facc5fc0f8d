"""Projecting 3D boxes into pinhole cameras, clipping against the near plane.

A box partly behind the camera is clipped by the plane z = ``near_m`` (camera frame, OpenCV axes:
x right, y down, z forward): its 2D box spans the projections of the corners in front of the plane
and of the points where the box's 12 edges cross it. Since the box is convex, that is the image
of the clipped solid. The result is then clipped to the image rectangle.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# The 12 edges of a box in lt3d.geometry.box_corners' corner order.
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]], dtype=np.int64
)
DEFAULT_NEAR_M = 0.1


@njit(cache=True, nogil=True)
def project_extent_kernel(
    corners_cam: np.ndarray, fx: float, fy: float, cx: float, cy: float, near_m: float, edges: np.ndarray
) -> tuple[float, float, float, float, bool]:
    """One box's 8 camera-frame corners -> unclipped image extent (x1, y1, x2, y2) of the part in
    front of the near plane, and whether any part is in front.
    """
    x1 = np.inf
    y1 = np.inf
    x2 = -np.inf
    y2 = -np.inf
    any_point = False
    for i in range(8):
        z = corners_cam[i, 2]
        if z >= near_m:
            u = fx * corners_cam[i, 0] / z + cx
            v = fy * corners_cam[i, 1] / z + cy
            x1 = min(x1, u)
            x2 = max(x2, u)
            y1 = min(y1, v)
            y2 = max(y2, v)
            any_point = True
    for e in range(edges.shape[0]):
        a = corners_cam[edges[e, 0]]
        b = corners_cam[edges[e, 1]]
        za = a[2] - near_m
        zb = b[2] - near_m
        if (za < 0.0) != (zb < 0.0):
            t = za / (za - zb)
            px = a[0] + t * (b[0] - a[0])
            py = a[1] + t * (b[1] - a[1])
            u = fx * px / near_m + cx
            v = fy * py / near_m + cy
            x1 = min(x1, u)
            x2 = max(x2, u)
            y1 = min(y1, v)
            y2 = max(y2, v)
            any_point = True
    return x1, y1, x2, y2, any_point


@njit(cache=True, nogil=True, inline="always")
def clip_to_image(
    x1: float, y1: float, x2: float, y2: float, width: float, height: float
) -> tuple[float, float, float, float, bool]:
    """An image extent clipped to [0, width] x [0, height], and whether anything is left."""
    x1 = min(max(x1, 0.0), width)
    x2 = min(max(x2, 0.0), width)
    y1 = min(max(y1, 0.0), height)
    y2 = min(max(y2, 0.0), height)
    return x1, y1, x2, y2, (x2 > x1) and (y2 > y1)


@njit(cache=True, nogil=True)
def project_box_kernel(
    corners_cam: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: float,
    height: float,
    near_m: float,
    edges: np.ndarray,
) -> tuple[float, float, float, float, bool]:
    """One box's 8 camera-frame corners -> clipped image box (x1, y1, x2, y2), visible flag."""
    x1, y1, x2, y2, any_point = project_extent_kernel(corners_cam, fx, fy, cx, cy, near_m, edges)
    if not any_point:
        return 0.0, 0.0, 0.0, 0.0, False
    return clip_to_image(x1, y1, x2, y2, width, height)


def world_to_camera(points: np.ndarray, cam_rot: np.ndarray, cam_trans: np.ndarray) -> np.ndarray:
    """Points (...,3) in the tables' frame -> camera frame, given the camera-to-frame pose (R, t)."""
    result: np.ndarray = (np.asarray(points, dtype=np.float64) - cam_trans) @ cam_rot
    return result


def project_boxes(
    corners: np.ndarray,
    cam_rot: np.ndarray,
    cam_trans: np.ndarray,
    intrinsics: tuple[float, ...],
    image_wh: tuple[int, int],
    near_m: float = DEFAULT_NEAR_M,
) -> tuple[np.ndarray, np.ndarray]:
    """(N,8,3) box corners -> (N,4) clipped image boxes and (N,) visibility in one camera.

    Args:
        corners: corners in the tables' frame (``lt3d.geometry.box_corners``).
        cam_rot: (3,3) camera-to-frame rotation.
        cam_trans: (3,) camera-to-frame translation, metres.
        intrinsics: (fx, fy, cx, cy), pixels.
        image_wh: image width and height, pixels.
        near_m: the clipping plane z = near_m in the camera frame, metres.
    """
    cam = world_to_camera(corners, cam_rot, cam_trans)
    boxes = np.zeros((len(cam), 4))
    visible = np.zeros(len(cam), dtype=bool)
    fx, fy, cx, cy = intrinsics
    for i in range(len(cam)):
        *box, vis = project_box_kernel(
            cam[i], fx, fy, cx, cy, float(image_wh[0]), float(image_wh[1]), near_m, BOX_EDGES
        )
        boxes[i] = box
        visible[i] = vis
    return boxes, visible


@njit(cache=True, nogil=True)
def _box_corners_kernel(center: np.ndarray, lwh: np.ndarray, quat: np.ndarray, out: np.ndarray) -> None:
    """Corners of one box (rotation from a (w, x, y, z) quaternion) into ``out`` (8,3)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    sx = (0.5, 0.5, 0.5, 0.5, -0.5, -0.5, -0.5, -0.5)
    sy = (0.5, -0.5, -0.5, 0.5, 0.5, -0.5, -0.5, 0.5)
    sz = (0.5, 0.5, -0.5, -0.5, 0.5, 0.5, -0.5, -0.5)
    for i in range(8):
        lx, ly, lz = sx[i] * lwh[0], sy[i] * lwh[1], sz[i] * lwh[2]
        out[i, 0] = center[0] + r00 * lx + r01 * ly + r02 * lz
        out[i, 1] = center[1] + r10 * lx + r11 * ly + r12 * lz
        out[i, 2] = center[2] + r20 * lx + r21 * ly + r22 * lz


@njit(cache=True, nogil=True)
def _to_camera(corners: np.ndarray, cam_rot: np.ndarray, cam_trans: np.ndarray, out: np.ndarray) -> None:
    for i in range(8):
        dx = corners[i, 0] - cam_trans[0]
        dy = corners[i, 1] - cam_trans[1]
        dz = corners[i, 2] - cam_trans[2]
        for k in range(3):
            out[i, k] = dx * cam_rot[0, k] + dy * cam_rot[1, k] + dz * cam_rot[2, k]


# Margin (m) of the bounding-sphere test: a sphere must clear a frustum plane by this much more than
# its radius, so that no rounding of the corner or projection arithmetic can bring a point back in.
_SPHERE_MARGIN_M = 1e-6


@njit(cache=True, nogil=True, inline="always")
def _outside_view(
    center: np.ndarray,
    radius: float,
    cam_rot: np.ndarray,
    cam_trans: np.ndarray,
    intr: np.ndarray,
    w: float,
    h: float,
    near_m: float,
) -> bool:
    """True if a sphere (``center`` in the tables' frame, ``radius`` m) lies wholly behind the near
    plane or wholly beyond one side of the image (u < 0, u > w, v < 0 or v > h for every point in
    front of the near plane): then the box inside it projects to no visible pixel, and its 8
    corners need not be projected. The test is exact in that direction (False says nothing).
    """
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    if not (fx > 0.0 and fy > 0.0):
        return False
    dx = center[0] - cam_trans[0]
    dy = center[1] - cam_trans[1]
    dz = center[2] - cam_trans[2]
    x = dx * cam_rot[0, 0] + dy * cam_rot[1, 0] + dz * cam_rot[2, 0]
    y = dx * cam_rot[0, 1] + dy * cam_rot[1, 1] + dz * cam_rot[2, 1]
    z = dx * cam_rot[0, 2] + dy * cam_rot[1, 2] + dz * cam_rot[2, 2]
    r = radius + _SPHERE_MARGIN_M
    if z + r < near_m:
        return True
    # Each image side is a plane through the camera centre: u < 0 <=> fx x + cx z < 0 for z > 0.
    if (fx * x + cx * z) < -r * np.sqrt(fx * fx + cx * cx):
        return True
    if (fx * x + (cx - w) * z) > r * np.sqrt(fx * fx + (cx - w) * (cx - w)):
        return True
    if (fy * y + cy * z) < -r * np.sqrt(fy * fy + cy * cy):
        return True
    below: bool = (fy * y + (cy - h) * z) > r * np.sqrt(fy * fy + (cy - h) * (cy - h))
    return below


@njit(cache=True, nogil=True, inline="always")
def _half_diagonal(lwh: np.ndarray) -> float:
    half: float = 0.5 * np.sqrt(lwh[0] * lwh[0] + lwh[1] * lwh[1] + lwh[2] * lwh[2])
    return half


@njit(cache=True, nogil=True, inline="always")
def _project_into(
    corners: np.ndarray,
    k: int,
    cam_rot: np.ndarray,
    cam_trans: np.ndarray,
    intr: np.ndarray,
    wh: np.ndarray,
    near_m: float,
    edges: np.ndarray,
    cam: np.ndarray,
) -> tuple[float, float, float, float, bool]:
    """Project one box's corners into camera row ``k`` (``cam`` is scratch space)."""
    _to_camera(corners, cam_rot[k], cam_trans[k], cam)
    return project_box_kernel(cam, intr[k, 0], intr[k, 1], intr[k, 2], intr[k, 3], wh[k, 0], wh[k, 1], near_m, edges)


@njit(cache=True, nogil=True)
def project_in_cameras_kernel(
    center: np.ndarray,
    lwh: np.ndarray,
    quat: np.ndarray,
    cam_index: np.ndarray,
    cam_rot: np.ndarray,
    cam_trans: np.ndarray,
    intr: np.ndarray,
    wh: np.ndarray,
    near_m: float,
    edges: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Each box projected into one given camera (``cam_index[i]``, -1 to skip) -> (N,4), (N,) visible."""
    n = center.shape[0]
    boxes = np.zeros((n, 4))
    visible = np.zeros(n, dtype=np.bool_)
    corners = np.zeros((8, 3))
    cam = np.zeros((8, 3))
    for i in range(n):
        k = cam_index[i]
        if k < 0:
            continue
        _box_corners_kernel(center[i], lwh[i], quat[i], corners)
        x1, y1, x2, y2, vis = _project_into(corners, k, cam_rot, cam_trans, intr, wh, near_m, edges, cam)
        boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3] = x1, y1, x2, y2
        visible[i] = vis
    return boxes, visible


@njit(cache=True, nogil=True)
def rescore_kernel(
    center: np.ndarray,
    lwh: np.ndarray,
    quat: np.ndarray,
    label: np.ndarray,
    sample: np.ndarray,
    cam_offsets: np.ndarray,
    cam_rot: np.ndarray,
    cam_trans: np.ndarray,
    intr: np.ndarray,
    wh: np.ndarray,
    det_offsets: np.ndarray,
    det_boxes: np.ndarray,
    n_labels: int,
    class_agnostic: bool,
    iou_threshold: float,
    near_m: float,
    edges: np.ndarray,
) -> np.ndarray:
    """Per box: status 1 (IoU >= threshold with a 2D detection in some camera), 0 (visible in some
    camera, no match), -1 (visible in none). Detections are grouped by (camera row, class):
    ``det_offsets[k * n_labels + c]`` starts camera k's class-c ones (``detections_per_camera``).
    """
    n = center.shape[0]
    status = np.full(n, -1, dtype=np.int8)
    corners = np.zeros((8, 3))
    cam = np.zeros((8, 3))
    for i in range(n):
        s = sample[i]
        if s < 0:
            continue
        radius = _half_diagonal(lwh[i])
        have_corners = False
        for k in range(cam_offsets[s], cam_offsets[s + 1]):
            # Most boxes are in view of one or two of a sample's cameras: rule the others out from
            # the centre before projecting 8 corners and 12 edges.
            if _outside_view(center[i], radius, cam_rot[k], cam_trans[k], intr[k], wh[k, 0], wh[k, 1], near_m):
                continue
            if not have_corners:
                _box_corners_kernel(center[i], lwh[i], quat[i], corners)
                have_corners = True
            x1, y1, x2, y2, vis = _project_into(corners, k, cam_rot, cam_trans, intr, wh, near_m, edges, cam)
            if not vis:
                continue
            if status[i] < 0:
                status[i] = 0
            area = (x2 - x1) * (y2 - y1)
            if class_agnostic:
                d_lo, d_hi = det_offsets[k * n_labels], det_offsets[(k + 1) * n_labels]
            elif label[i] < 0:
                continue
            else:  # only this class's detections of the camera
                d_lo, d_hi = det_offsets[k * n_labels + label[i]], det_offsets[k * n_labels + label[i] + 1]
            for d in range(d_lo, d_hi):
                ix = min(x2, det_boxes[d, 2]) - max(x1, det_boxes[d, 0])
                iy = min(y2, det_boxes[d, 3]) - max(y1, det_boxes[d, 1])
                if ix <= 0.0 or iy <= 0.0:
                    continue
                inter = ix * iy
                other = (det_boxes[d, 2] - det_boxes[d, 0]) * (det_boxes[d, 3] - det_boxes[d, 1])
                if inter / (area + other - inter) >= iou_threshold:
                    status[i] = 1
                    break
            if status[i] == 1:  # matched: other cameras cannot change the outcome
                break
    return status


@njit(cache=True, nogil=True)
def project_into_sample_cameras_kernel(
    center: np.ndarray,
    lwh: np.ndarray,
    quat: np.ndarray,
    sample: np.ndarray,
    cam_offsets: np.ndarray,
    cam_rot: np.ndarray,
    cam_trans: np.ndarray,
    intr: np.ndarray,
    wh: np.ndarray,
    near_m: float,
    edges: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every box into every camera of its sample (``cam_offsets[s]:cam_offsets[s+1]``).

    Returns, per visible (box, camera) pair: box index (P,), camera row (P,), clipped image box
    (P,4), truncation (P,) = 1 - clipped area / unclipped area of the projected extent, and depth
    (P,) of the box centre along the optical axis, m.
    """
    n = center.shape[0]
    cap = 0
    for i in range(n):
        if sample[i] >= 0:
            cap += cam_offsets[sample[i] + 1] - cam_offsets[sample[i]]
    box_index = np.empty(cap, np.int64)
    cam_row = np.empty(cap, np.int64)
    boxes = np.empty((cap, 4))
    truncation = np.empty(cap)
    depth = np.empty(cap)
    corners = np.zeros((8, 3))
    cam = np.zeros((8, 3))
    p = 0
    for i in range(n):
        s = sample[i]
        if s < 0:
            continue
        radius = _half_diagonal(lwh[i])
        have_corners = False
        for k in range(cam_offsets[s], cam_offsets[s + 1]):
            if _outside_view(center[i], radius, cam_rot[k], cam_trans[k], intr[k], wh[k, 0], wh[k, 1], near_m):
                continue  # not visible there (skipped below too), without projecting the corners
            if not have_corners:
                _box_corners_kernel(center[i], lwh[i], quat[i], corners)
                have_corners = True
            _to_camera(corners, cam_rot[k], cam_trans[k], cam)
            ux1, uy1, ux2, uy2, front = project_extent_kernel(
                cam, intr[k, 0], intr[k, 1], intr[k, 2], intr[k, 3], near_m, edges
            )
            if not front:
                continue
            x1, y1, x2, y2, visible = clip_to_image(ux1, uy1, ux2, uy2, wh[k, 0], wh[k, 1])
            if not visible:
                continue
            full = (ux2 - ux1) * (uy2 - uy1)
            box_index[p] = i
            cam_row[p] = k
            boxes[p, 0], boxes[p, 1], boxes[p, 2], boxes[p, 3] = x1, y1, x2, y2
            truncation[p] = 1.0 - (x2 - x1) * (y2 - y1) / full if full > 0 else 0.0
            d = 0.0
            for c in range(8):
                d += cam[c, 2]
            depth[p] = d / 8.0
            p += 1
    return box_index[:p], cam_row[:p], boxes[:p], truncation[:p], depth[:p]

"""Camera rigs as arrays: per-sample camera rows, poses, intrinsics, and 2D detections per camera."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from lt3d.errors import LT3DError
from lt3d.geometry import quat_to_matrix
from lt3d.tables.schema import CAM_INTRINSIC_COLS, QUAT_WXYZ_COLS, TableKind
from lt3d.tables.table import Table, column_codes, table_from_columns, table_quaternions


@dataclass(frozen=True)
class CameraRig:
    """Cameras of every sample, rows grouped by sample.

    Attributes:
        samples: sample tokens; ``offsets[i]:offsets[i+1]`` are sample i's camera rows.
        keys: "sample|camera" per row.
        rot, trans: (K,3,3), (K,3) camera-to-frame poses.
        intr: (K,4) fx, fy, cx, cy.
        wh: (K,2) image width, height.
    """

    samples: list[str]
    offsets: np.ndarray
    keys: list[str]
    cameras: list[str]
    rot: np.ndarray
    trans: np.ndarray
    intr: np.ndarray
    wh: np.ndarray

    @classmethod
    def from_table(cls, cameras: Table) -> CameraRig:
        if cameras.kind is not TableKind.CAMERAS:
            raise LT3DError(f"expected a cameras table, got {cameras.kind.value}")
        tokens = np.asarray(cameras.data.column("sample_token").to_pylist(), dtype=object)
        order = np.argsort(tokens.astype(str), kind="stable")
        cams = cameras.take(order)
        tokens = tokens[order]
        samples, first = np.unique(tokens.astype(str), return_index=True)
        offsets = np.r_[first, len(tokens)].astype(np.int64)
        quat = np.stack([cams.col(c).astype(np.float64) for c in QUAT_WXYZ_COLS], axis=1)
        names = [str(c) for c in cams.data.column("camera").to_pylist()]
        return cls(
            samples=[str(s) for s in samples],
            offsets=offsets,
            keys=[f"{t}|{c}" for t, c in zip(tokens, names)],
            cameras=names,
            rot=quat_to_matrix(quat) if len(quat) else np.zeros((0, 3, 3)),
            trans=np.stack([cams.col(c).astype(np.float64) for c in ("tx", "ty", "tz")], axis=1),
            intr=np.stack([cams.col(c).astype(np.float64) for c in CAM_INTRINSIC_COLS], axis=1),
            wh=np.stack([cams.col("width"), cams.col("height")], axis=1).astype(np.float64),
        )


def project_into_sample_cameras(
    center: np.ndarray, lwh: np.ndarray, quat: np.ndarray, sample: np.ndarray, rig: CameraRig, near_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every box into every camera of its sample (``sample``: (N,) row of ``rig.samples``, -1 for
    none), the visible (box, camera) pairs in box order: box index (P,), camera row (P,), clipped
    image box (P,4), truncation (P,), centre depth (P,) m (``project_into_sample_cameras_kernel``).
    Row ranges run in parallel threads; the pairs come back in the order one call gives.
    """
    from lt3d.cameras.projection import BOX_EDGES, project_into_sample_cameras_kernel
    from lt3d.parallel import map_row_chunks

    def pairs_of_rows(lo: int, hi: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        box_index, cam_row, boxes, truncation, depth = project_into_sample_cameras_kernel(
            center[lo:hi],
            lwh[lo:hi],
            quat[lo:hi],
            sample[lo:hi],
            rig.offsets,
            rig.rot,
            rig.trans,
            rig.intr,
            rig.wh,
            near_m,
            BOX_EDGES,
        )
        return box_index + lo, cam_row, boxes, truncation, depth

    parts = map_row_chunks(pairs_of_rows, len(center))
    box_index, cam_row, boxes, truncation, depth = (np.concatenate(arrays) for arrays in zip(*parts))
    return box_index, cam_row, boxes, truncation, depth


CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (0.5, -0.5) for sy in (0.5, -0.5) for sz in (0.5, -0.5)])


def corner_boxes(
    center: np.ndarray,
    lwh: np.ndarray,
    quat: np.ndarray,
    box_index: np.ndarray,
    cam_row: np.ndarray,
    rig: CameraRig,
    min_depth_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Image boxes of (box, camera) pairs as mmdet3d-era releases compute them (the IJCV
    late-fusion release's ``build_projected_boxes``): only the corners deeper than ``min_depth_m``
    are projected (no clipping of the edges at a near plane), their pixel coordinates truncated to
    integers, and the box of those corners clipped to the image. Returns (P,4) boxes and (P,)
    whether the pair has one (some corner deep enough, non-zero width and height).
    """
    if not len(box_index):
        return np.zeros((0, 4)), np.zeros(0, bool)
    rot_box = quat_to_matrix(quat[box_index])
    local = CORNER_SIGNS[None] * lwh[box_index][:, None, :]
    corners = center[box_index][:, None, :] + np.einsum("pij,pkj->pki", rot_box, local)
    in_cam = np.einsum("pki,pij->pkj", corners - rig.trans[cam_row][:, None, :], rig.rot[cam_row])
    depth = in_cam[..., 2]
    valid = depth > min_depth_m
    safe = np.where(valid, depth, 1.0)
    fx, fy, cx, cy = (rig.intr[cam_row, k][:, None] for k in range(4))
    u = np.trunc(np.where(valid, fx * in_cam[..., 0] / safe + cx, np.nan))
    v = np.trunc(np.where(valid, fy * in_cam[..., 1] / safe + cy, np.nan))
    width, height = rig.wh[cam_row, 0], rig.wh[cam_row, 1]
    has = valid.any(1)
    with np.errstate(invalid="ignore"):
        x1 = np.clip(np.nanmin(np.where(has[:, None], u, 0.0), 1), 0, width)
        x2 = np.clip(np.nanmax(np.where(has[:, None], u, 0.0), 1), 0, width)
        y1 = np.clip(np.nanmin(np.where(has[:, None], v, 0.0), 1), 0, height)
        y2 = np.clip(np.nanmax(np.where(has[:, None], v, 0.0), 1), 0, height)
    return np.stack([x1, y1, x2, y2], 1), has & (x2 - x1 > 0) & (y2 - y1 > 0)


def camera_rows(table: Table, rig: CameraRig) -> np.ndarray:
    """(N,) the rig row of each row's (sample_token, camera), -1 where the rig has none.

    From the codes of the two columns (plain or dictionary-encoded strings) through a (sample,
    camera name) grid of rig rows: no per-row string is built.
    """
    if not rig.cameras:
        return np.full(len(table), -1, np.int64)
    names = sorted(set(rig.cameras))
    grid = np.full((len(rig.samples), len(names)), -1, np.int64)
    rig_sample = np.repeat(np.arange(len(rig.samples)), np.diff(rig.offsets))
    grid[rig_sample, np.searchsorted(names, rig.cameras)] = np.arange(len(rig.cameras))
    sample = column_codes(table, "sample_token", rig.samples)
    camera = column_codes(table, "camera", names)
    known = (sample >= 0) & (camera >= 0)
    return np.where(known, grid[np.maximum(sample, 0), np.maximum(camera, 0)], -1)


def box_arrays(table: Table) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,3) centres, (N,3) lwh and (N,4) quaternions of a Boxes3D table."""
    center = np.stack([table.col(c).astype(np.float64) for c in ("x", "y", "z")], axis=1).reshape(-1, 3)
    lwh = np.stack([table.col(c).astype(np.float64) for c in ("length", "width", "height")], axis=1).reshape(-1, 3)
    return center, lwh, table_quaternions(table)


def assign_cameras(boxes: Table, rig: CameraRig, near_m: float) -> np.ndarray:
    """(N,) the rig row of the camera that sees each box's centre, -1 where none does.

    For detections merged across cameras (a nuScenes results JSON from FCOS3D has no ``camera``):
    the centre, in the camera frame (``rot``/``trans`` are camera-to-frame), must lie ``near_m`` in
    front of the camera and project inside its image; where several cameras see it (image
    overlaps), the one whose image centre it projects nearest to wins, in units of the image's
    half width and height (so cameras of different resolutions compare fairly).
    """
    n = len(boxes)
    out = np.full(n, -1, dtype=np.int64)
    if n == 0 or not len(rig.keys):
        return out
    sample = column_codes(boxes, "sample_token", rig.samples)
    centre = np.stack([boxes.col(c).astype(np.float64) for c in ("x", "y", "z")], axis=1)
    has_rig = sample >= 0
    counts = np.diff(rig.offsets)
    best = np.full(n, np.inf)
    for j in range(int(counts.max()) if len(counts) else 0):
        rows = np.flatnonzero(has_rig)
        rows = rows[counts[sample[rows]] > j]
        k = rig.offsets[sample[rows]] + j
        # frame -> camera: R^T (x - t), as row vectors (x - t) @ R
        p = np.einsum("ni,nij->nj", centre[rows] - rig.trans[k], rig.rot[k])
        fx, fy, cx, cy = rig.intr[k].T
        w, h = rig.wh[k].T
        with np.errstate(divide="ignore", invalid="ignore"):
            u = fx * p[:, 0] / p[:, 2] + cx
            v = fy * p[:, 1] / p[:, 2] + cy
        inside = (p[:, 2] > near_m) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        dist = np.where(inside, ((u - w / 2) / (w / 2)) ** 2 + ((v - h / 2) / (h / 2)) ** 2, np.inf)
        better = dist < best[rows]
        best[rows[better]] = dist[better]
        out[rows[better]] = k[better]
    return out


def camera_boxes_to_2d(rgb: Table, rig: CameraRig, near_m: float) -> Table:
    """Project 3D camera detections into their camera -> Boxes2D: the ``camera`` column's camera,
    or, for detections merged across cameras (no such column), the camera that sees the centre
    (``assign_cameras``); boxes no camera sees are dropped.
    """
    from lt3d.cameras.projection import BOX_EDGES, project_in_cameras_kernel

    if rgb.has("camera"):
        key_codes = camera_rows(rgb, rig)
    else:
        key_codes = assign_cameras(rgb, rig, near_m)
    center, lwh, quat = box_arrays(rgb)
    boxes, visible = project_in_cameras_kernel(
        center, lwh, quat, key_codes, rig.rot, rig.trans, rig.intr, rig.wh, near_m, BOX_EDGES
    )
    kept = rgb.filter(visible)
    camera = (
        kept.data.column("camera")
        if rgb.has("camera")
        else pa.array(
            np.asarray(rig.cameras, dtype=object)[key_codes[visible]] if visible.any() else np.zeros(0, dtype=object),
            pa.string(),
        )
    )
    cols = {
        "sample_token": kept.data.column("sample_token"),
        "camera": camera,
        "label": kept.data.column("label"),
        "score": kept.data.column("score"),
    }
    cols.update({c: boxes[visible, i] for i, c in enumerate(("x1", "y1", "x2", "y2"))})
    return table_from_columns(
        cols, TableKind.BOXES2D, taxonomy=rgb.taxonomy, provenance=(*rgb.provenance, {"stage": "project-rgb-3d-to-2d"})
    )


def detections_per_camera(
    boxes2d: Table, rig: CameraRig, labels: list[str]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """2D detections grouped by camera row, then by class: (K*L+1,) offsets — camera row k's
    class-l detections are ``offsets[k*L+l] : offsets[k*L+l+1]``, all of camera k's
    ``offsets[k*L] : offsets[(k+1)*L]`` (L = len(labels)) — (M,4) boxes, (M,) label codes.
    """
    n_labels = len(labels)
    label = column_codes(boxes2d, "label", labels)
    cell = camera_rows(boxes2d, rig) * n_labels + label
    keep = (cell >= 0) & (label >= 0)
    rows = np.flatnonzero(keep)[np.argsort(cell[keep], kind="stable")]
    boxes = np.stack([boxes2d.col(c).astype(np.float64) for c in ("x1", "y1", "x2", "y2")], axis=1)[rows]
    offsets = np.r_[0, np.cumsum(np.bincount(cell[rows], minlength=len(rig.keys) * n_labels))].astype(np.int64)
    return offsets, boxes, label[rows]


FAR_FROM_CAMERAS_M = 500.0  # no camera of a sample sees a box this far: frames must differ


def check_frames_by_geometry(stage: str, boxes: Table, cameras: Table, rig: CameraRig) -> None:
    """A cameras table that declares no frame (written before frames were declared) is checked
    by geometry: when the median box lies kilometres from every camera of its sample, the boxes
    and the camera poses are in different frames (ego boxes against camera-to-global poses).
    """
    if cameras.frame is not None or not len(boxes) or not len(rig.samples):
        return
    sample = column_codes(boxes, "sample_token", rig.samples)
    rows = np.flatnonzero(sample >= 0)
    if not len(rows):
        return
    centre = np.stack([boxes.col(c).astype(np.float64)[rows] for c in ("x", "y", "z")], axis=1)
    first = rig.offsets[sample[rows]]  # a sample's cameras sit within metres of each other: one is enough
    distance = np.linalg.norm(centre - rig.trans[first], axis=1)
    median = float(np.median(distance))
    if median > FAR_FROM_CAMERAS_M:
        raise LT3DError(
            f"stage '{stage}': the boxes lie {median / 1000:.1f} km (median) from their samples' cameras; "
            f"the boxes ({boxes.frame.value if boxes.frame else 'undeclared frame'}) and the cameras table "
            "(no frame declared) look like different frames (ego vs global?)"
        )

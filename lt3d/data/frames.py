"""Building Frames and Cameras tables from poses (shared by every dataset reader)."""

from __future__ import annotations

from typing import Any

import numpy as np

from lt3d.geometry import matrix_to_quat, quat_to_matrix
from lt3d.tables.schema import CAM_POSE_COLS, EGO_POSE_COLS, Frame, TableKind
from lt3d.tables.table import Table, table_from_columns


def frames_table(
    tokens: list[str], scenes: list[str], timestamps_us: list[int], ego2global: np.ndarray, provenance: dict[str, Any]
) -> Table:
    """Frames from (S,4,4) ego-to-global poses of each sample's LiDAR keyframe."""
    ego2global = np.asarray(ego2global, dtype=np.float64).reshape(-1, 4, 4)
    quat = matrix_to_quat(ego2global[:, :3, :3]) if len(ego2global) else np.zeros((0, 4))
    pose = np.concatenate([ego2global[:, :3, 3], quat], axis=1)
    cols = {
        "sample_token": np.asarray(tokens, dtype=object),
        "scene": np.asarray(scenes, dtype=object),
        "timestamp_us": np.asarray(timestamps_us, dtype=np.int64),
    }
    cols.update({c: pose[:, i] for i, c in enumerate(EGO_POSE_COLS)})
    return table_from_columns(cols, TableKind.FRAMES, provenance=(provenance,))


def cameras_table(
    tokens: list[str],
    cameras: list[str],
    sizes_wh: np.ndarray,
    intrinsics: np.ndarray,
    cam2global: np.ndarray,
    image_paths: list[str] | None,
    provenance: dict[str, Any],
    frame: Frame = Frame.GLOBAL,
) -> Table:
    """Cameras from (K,2) image sizes, (K,3,3) intrinsics and (K,4,4) camera-to-``frame`` poses
    (global for nuScenes, ego for AV2); the table declares its frame, so that every stage that
    projects boxes with it can check the boxes' frame against it.
    """
    intrinsics = np.asarray(intrinsics, dtype=np.float64).reshape(-1, 3, 3)
    cam2global = np.asarray(cam2global, dtype=np.float64).reshape(-1, 4, 4)
    quat = matrix_to_quat(cam2global[:, :3, :3]) if len(cam2global) else np.zeros((0, 4))
    pose = np.concatenate([cam2global[:, :3, 3], quat], axis=1)
    sizes_wh = np.asarray(sizes_wh, dtype=np.int64).reshape(-1, 2)
    cols = {
        "sample_token": np.asarray(tokens, dtype=object),
        "camera": np.asarray(cameras, dtype=object),
        "width": sizes_wh[:, 0],
        "height": sizes_wh[:, 1],
        "fx": intrinsics[:, 0, 0],
        "fy": intrinsics[:, 1, 1],
        "cx": intrinsics[:, 0, 2],
        "cy": intrinsics[:, 1, 2],
    }
    cols.update({c: pose[:, i] for i, c in enumerate(CAM_POSE_COLS)})
    if image_paths is not None:
        cols["image_path"] = np.asarray(image_paths, dtype=object)
    return table_from_columns(cols, TableKind.CAMERAS, frame=frame, provenance=(provenance,))


def pose_matrix(translation: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """(N,3) translations + (N,4) quaternions -> (N,4,4) homogeneous transforms."""
    translation = np.asarray(translation, dtype=np.float64).reshape(-1, 3)
    out = np.tile(np.eye(4), (len(translation), 1, 1))
    out[:, :3, :3] = quat_to_matrix(np.asarray(quat_wxyz, dtype=np.float64).reshape(-1, 4))
    out[:, :3, 3] = translation
    return out

"""Reader for mmdet3d "info_version 1.1" nuScenes infos (pickle converted to JSON).

Gives Boxes3D ground truth in the **global** frame, plus Frames and Cameras tables, from one
infos file: boxes are ``[x, y, z, l, w, h, yaw]`` at the geometric centre in the LIDAR_TOP frame and
are mapped lidar -> ego -> global with ``lidar2ego`` and ``ego2global``. Labels use the 10-class
``nuscenes`` taxonomy; instances with label -1 (a category outside the 10) are dropped.

The camera-to-global pose is ``ego2global @ lidar2ego @ inv(lidar2cam)``: the infos' ``lidar2cam``
already includes the ego motion between the LiDAR and camera timestamps.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lt3d.errors import LT3DError
from lt3d.geometry import matrix_to_quat, quat_to_yaw, wrap_angle
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import Table, table_from_columns
from lt3d.data.frames import cameras_table, frames_table

INFO_CLASSES = ("car", "truck", "trailer", "bus", "construction_vehicle", "bicycle", "motorcycle", "pedestrian",
                "traffic_cone", "barrier")


@dataclass(frozen=True)
class InfosTables:
    gt: Table
    frames: Table
    cameras: Table
    dropped_unlabelled: int


def lidar_boxes_to_global(bbox_3d: np.ndarray, velocity: np.ndarray, lidar2global: np.ndarray) -> dict[str, np.ndarray]:
    """(N,7) LiDAR boxes [x,y,z,l,w,h,yaw] and (N,2) velocities -> global-frame Boxes3D columns."""
    rot, trans = lidar2global[:3, :3], lidar2global[:3, 3]
    center = bbox_3d[:, :3] @ rot.T + trans
    yaw = bbox_3d[:, 6]
    cy, sy = np.cos(yaw), np.sin(yaw)
    box_rot = np.zeros((len(yaw), 3, 3))
    box_rot[:, 0, 0], box_rot[:, 0, 1], box_rot[:, 1, 0], box_rot[:, 1, 1], box_rot[:, 2, 2] = cy, -sy, sy, cy, 1
    global_rot = rot[None] @ box_rot
    # nuScenes boxes are gravity-aligned in the global frame: keep the global heading only (the
    # LiDAR-frame yaw would otherwise inherit the ego's pitch and roll).
    global_yaw = wrap_angle(quat_to_yaw(matrix_to_quat(global_rot))) if len(yaw) else np.zeros(0)
    vel3 = np.concatenate([velocity, np.zeros((len(velocity), 1))], axis=1) @ rot.T
    return {
        "x": center[:, 0], "y": center[:, 1], "z": center[:, 2],
        "length": bbox_3d[:, 3], "width": bbox_3d[:, 4], "height": bbox_3d[:, 5],
        "yaw": global_yaw, "vx": vel3[:, 0], "vy": vel3[:, 1],
    }


def read_infos(path: str | Path) -> InfosTables:
    """Read an mmdet3d infos JSON (``*.infos.json``) into GT, Frames and Cameras tables."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        data_list = doc["data_list"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise LT3DError(f"{path}: not a readable mmdet3d infos JSON ({exc})") from None
    gt_cols: dict[str, list] = {}
    tokens, timestamps, ego_poses = [], [], []
    cam_rows: dict[str, list] = {"token": [], "camera": [], "wh": [], "K": [], "pose": [], "path": []}
    dropped = 0
    for info in data_list:
        token = info["token"]
        ego2global = np.asarray(info["ego2global"], dtype=np.float64)
        lidar2ego = np.asarray(info["lidar_points"]["lidar2ego"], dtype=np.float64)
        lidar2global = ego2global @ lidar2ego
        tokens.append(token)
        timestamps.append(int(round(info["timestamp"] * 1e6)))
        ego_poses.append(ego2global)
        instances = [inst for inst in info["instances"] if inst["bbox_label_3d"] >= 0]
        dropped += len(info["instances"]) - len(instances)
        boxes = np.asarray([inst["bbox_3d"] for inst in instances], dtype=np.float64).reshape(-1, 7)
        vel = np.asarray([inst["velocity"] for inst in instances], dtype=np.float64).reshape(-1, 2)
        cols = lidar_boxes_to_global(boxes, vel, lidar2global)
        cols["sample_token"] = [token] * len(instances)
        cols["label"] = [INFO_CLASSES[inst["bbox_label_3d"]] for inst in instances]
        cols["num_lidar_pts"] = [int(inst["num_lidar_pts"]) for inst in instances]
        cols["num_radar_pts"] = [int(inst["num_radar_pts"]) for inst in instances]
        for key, values in cols.items():
            gt_cols.setdefault(key, []).extend(np.asarray(values).tolist())
        for camera, image in info["images"].items():
            lidar2cam = np.asarray(image["lidar2cam"], dtype=np.float64)
            cam_rows["token"].append(token)
            cam_rows["camera"].append(camera)
            cam_rows["wh"].append((image.get("width", 1600), image.get("height", 900)))
            cam_rows["K"].append(np.asarray(image["cam2img"], dtype=np.float64)[:3, :3])
            cam_rows["pose"].append(lidar2global @ np.linalg.inv(lidar2cam))
            cam_rows["path"].append(str(path.parent / image.get("img_path_rel", image["img_path"])))
    provenance = {"tool": "read_infos", "source": str(path)}
    gt = table_from_columns(
        {k: np.asarray(v, dtype=object if k in ("sample_token", "label") else None) for k, v in gt_cols.items()},
        TableKind.BOXES3D, frame=Frame.GLOBAL, taxonomy="nuscenes", provenance=(provenance,), samples=tuple(tokens),
    )
    frames = frames_table(tokens, [doc.get("metainfo", {}).get("version", "")] * len(tokens), timestamps,
                          np.asarray(ego_poses), provenance)
    cameras = cameras_table(cam_rows["token"], cam_rows["camera"], np.asarray(cam_rows["wh"]), np.asarray(cam_rows["K"]),
                            np.asarray(cam_rows["pose"]), cam_rows["path"], provenance)
    return InfosTables(gt=gt, frames=frames, cameras=cameras, dropped_unlabelled=dropped)

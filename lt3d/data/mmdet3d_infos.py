"""Reader for mmdet3d "info_version 1.1" nuScenes infos: the ``.pkl`` that mmdetection3d's
``tools/create_data.py`` writes (read with a restricted unpickler: plain containers and numpy
scalars/arrays only, no mmdet3d import, anything else refused) or a JSON conversion of it.

Gives Boxes3D ground truth in the **global** frame, plus Frames and Cameras tables, from one
infos file: boxes are ``[x, y, z, l, w, h, yaw]`` at the geometric centre in the LIDAR_TOP frame and
are mapped lidar -> ego -> global with ``lidar2ego`` and ``ego2global``. Labels use the 10-class
``nuscenes`` taxonomy, ids resolved through the file's own ``metainfo.categories`` when present;
instances with label -1 (a category outside the 10) are dropped. Attributes come from
``cam_instances[...].attr_label`` (the camera instance whose centre, taken back to the LiDAR frame,
lies on the 3D instance's); an instance no camera sees has none.

The camera-to-global pose is ``ego2global @ lidar2ego @ inv(lidar2cam)``: the infos' ``lidar2cam``
already includes the ego motion between the LiDAR and camera timestamps. Files are found where
mmdetection3d's data prefixes put them: ``<infos folder>/<path>`` or
``<infos folder>/samples/<CHANNEL>/<file name>``. The older layout (``infos`` with ``gt_boxes`` /
``gt_names``, as mmdetection3d 1.0 wrote it) is mapped as its ``update_infos_to_v2.py`` does.
Image sizes come from the infos when they hold
them, else 1600 x 900 (every nuScenes camera). Frames' ``scene`` is the sample's ``scene_token``
when the infos hold one, else its log (the LiDAR file name's prefix).
"""

from __future__ import annotations

import io
import json
import pickle
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lt3d.data.frames import cameras_table, frames_table
from lt3d.errors import LT3DError
from lt3d.geometry import matrix_to_quat, quat_to_yaw, wrap_angle
from lt3d.tables.gt_dir import GTDir
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import table_from_columns

INFO_CLASSES = (
    "car",
    "truck",
    "trailer",
    "bus",
    "construction_vehicle",
    "bicycle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "barrier",
)
# mmdetection3d's nuScenes attribute ids (``attr_label``); 8 is "no attribute".
INFO_ATTRIBUTES = (
    "cycle.with_rider",
    "cycle.without_rider",
    "pedestrian.moving",
    "pedestrian.standing",
    "pedestrian.sitting_lying_down",
    "vehicle.moving",
    "vehicle.parked",
    "vehicle.stopped",
    None,
)
NUSCENES_IMAGE_WH = (1600, 900)
# What a pickled infos file may reference: numpy arrays, scalars and dtypes (both numpy 1 and 2
# module names) and the codec numpy uses for bytes. Anything else (a class, a function) is refused.
NUMPY_PICKLE_GLOBALS = {
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy", "dtype"),
    ("numpy", "ndarray"),
    ("_codecs", "encode"),
}


class _InfosUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in NUMPY_PICKLE_GLOBALS:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}: an infos file holds only data")
        return super().find_class(module, name)


def _plain(value: Any) -> Any:
    """Numpy scalars and arrays -> Python numbers and lists, so a .pkl reads like its JSON."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def load_infos_document(path: str | Path) -> dict[str, Any]:
    """The infos document (``metainfo``, ``data_list``) of a ``.pkl`` or JSON infos file.

    Raises:
        LT3DError: unreadable file, a pickle referencing anything but numpy data, or a document
            without a ``data_list`` of samples.
    """
    path = Path(path)
    if not path.is_file():
        raise LT3DError(f"{path}: no such file")
    try:
        raw = path.read_bytes()
        if raw[:1] == b"\x80":  # a pickle's PROTO opcode
            doc = _plain(_InfosUnpickler(io.BytesIO(raw)).load())
        else:
            doc = json.loads(raw)
    except (OSError, pickle.UnpicklingError, EOFError, ValueError, UnicodeDecodeError) as exc:
        raise LT3DError(f"{path}: not a readable mmdet3d infos file ({exc})") from None
    if isinstance(doc, dict) and isinstance(doc.get("infos"), list) and "data_list" not in doc:
        doc = _from_older_layout(doc, path)
    if not isinstance(doc, dict) or not isinstance(doc.get("data_list"), list):
        raise LT3DError(f"{path}: not an mmdet3d infos file (no 'data_list' of samples)")
    return doc


def _pose(translation: Sequence[float], rotation_wxyz: Sequence[float]) -> list[Any]:
    from lt3d.data.frames import pose_matrix

    result: list[Any] = pose_matrix(np.asarray([translation], np.float64), np.asarray([rotation_wxyz], np.float64))[
        0
    ].tolist()
    return result


def _from_older_layout(doc: dict[str, Any], path: Path) -> dict[str, Any]:
    """The older layout (``infos`` with ``gt_boxes``/``gt_names``, ``cams``, translation +
    quaternion poses) in the v1.x one, field by field as mmdetection3d's ``update_infos_to_v2.py``
    maps it: ``bbox_3d`` is ``gt_boxes`` unchanged (the v1.0 coordinate convention: infos written by
    mmdetection3d < 1.0 used another box layout and must be regenerated), ``lidar2cam`` the inverse
    of ``sensor2lidar``, the timestamp in seconds.
    """
    classes = list(INFO_CLASSES)
    data_list = []
    try:
        for info in doc["infos"]:
            names = list(info.get("gt_names", []))
            boxes = np.asarray(info.get("gt_boxes", np.zeros((0, 7))), np.float64).reshape(-1, 7)
            velocity = np.asarray(info.get("gt_velocity", np.zeros((len(boxes), 2))), np.float64).reshape(-1, 2)
            instances = [
                {
                    "bbox_3d": boxes[i].tolist(),
                    "velocity": velocity[i].tolist(),
                    "bbox_label_3d": classes.index(n) if n in classes else -1,
                    "num_lidar_pts": int(info["num_lidar_pts"][i]),
                    "num_radar_pts": int(info["num_radar_pts"][i]),
                }
                for i, n in enumerate(names)
            ]
            images = {}
            for cam, c in (info.get("cams") or {}).items():
                sensor2lidar = np.eye(4)
                sensor2lidar[:3, :3] = np.asarray(c["sensor2lidar_rotation"], np.float64)
                sensor2lidar[:3, 3] = np.asarray(c["sensor2lidar_translation"], np.float64)
                cam2img = np.eye(4)
                cam2img[:3, :3] = np.asarray(c["cam_intrinsic"], np.float64)
                images[cam] = {
                    "img_path": Path(c["data_path"]).name,
                    "cam2img": cam2img.tolist(),
                    "lidar2cam": np.linalg.inv(sensor2lidar).tolist(),
                }
            data_list.append(
                {
                    "token": info["token"],
                    "timestamp": info["timestamp"] / 1e6,
                    "images": images,
                    "instances": instances,
                    "ego2global": _pose(info["ego2global_translation"], info["ego2global_rotation"]),
                    "lidar_points": {
                        "lidar_path": Path(info["lidar_path"]).name,
                        "lidar2ego": _pose(info["lidar2ego_translation"], info["lidar2ego_rotation"]),
                    },
                    **({"scene_token": info["scene_token"]} if "scene_token" in info else {}),
                }
            )
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise LT3DError(f"{path}: an infos file of the older layout lacks or mistypes a field ({exc!r})") from None
    return {"metainfo": {"version": (doc.get("metadata") or {}).get("version", "")}, "data_list": data_list}


def infos_file(root: Path, name: str, channel: str) -> Path:
    """Where mmdetection3d's data prefixes put a sensor file named in an infos file."""
    for candidate in (root / name, root / "samples" / channel / Path(name).name):
        if candidate.is_file():
            return candidate
    return root / name


def info_classes(doc: dict[str, Any]) -> tuple[str, ...]:
    """The label of each ``bbox_label_3d`` id: the infos' own ``metainfo.categories`` when present."""
    categories = (doc.get("metainfo") or {}).get("categories")
    if isinstance(categories, dict) and categories:
        by_id = {int(i): str(name) for name, i in categories.items()}
        return tuple(by_id.get(i, "") for i in range(max(by_id) + 1))
    return INFO_CLASSES


def _instance_attributes(info: dict[str, Any], boxes_lidar: np.ndarray) -> list[str | None]:
    """Attribute name of each 3D instance from the camera instances (``attr_label``): a camera
    instance's box centre (the same 3D centre, in that camera's frame) taken back to the LiDAR frame
    lands on its 3D instance's; the nearest within 0.5 m wins.
    """
    out: list[str | None] = [None] * len(boxes_lidar)
    if not len(boxes_lidar):
        return out
    for camera, instances in (info.get("cam_instances") or {}).items():
        image = (info.get("images") or {}).get(camera)
        if not instances or image is None or "lidar2cam" not in image:
            continue
        cam2lidar = np.linalg.inv(np.asarray(image["lidar2cam"], dtype=np.float64))
        for inst in instances:
            label = inst.get("attr_label")
            box = inst.get("bbox_3d")
            if label is None or box is None or not 0 <= int(label) < len(INFO_ATTRIBUTES):
                continue
            centre_cam = np.array([box[0], box[1], box[2], 1.0])  # [x, y, z, l, h, w, yaw], the 3D box's centre
            centre = (cam2lidar @ centre_cam)[:3]
            dist = np.linalg.norm(boxes_lidar[:, :3] - centre, axis=1)
            nearest = int(np.argmin(dist))
            if dist[nearest] < 0.5 and out[nearest] is None:
                out[nearest] = INFO_ATTRIBUTES[int(label)]
    return out


@dataclass(frozen=True)
class InfosTables(GTDir):
    """The GT_DIR tables of an infos file (no bike racks: the infos carry none), and how many of
    its boxes lie outside the 10 detection classes (dropped).
    """

    dropped_unlabelled: int = 0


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
        "x": center[:, 0],
        "y": center[:, 1],
        "z": center[:, 2],
        "length": bbox_3d[:, 3],
        "width": bbox_3d[:, 4],
        "height": bbox_3d[:, 5],
        "yaw": global_yaw,
        "vx": vel3[:, 0],
        "vy": vel3[:, 1],
    }


def read_infos(path: str | Path) -> InfosTables:
    """Read an mmdet3d infos file (``.pkl`` or JSON) into GT, Frames and Cameras tables."""
    path = Path(path)
    return infos_tables(load_infos_document(path), path)


def infos_tables(doc: dict[str, Any], path: Path) -> InfosTables:
    """GT, Frames and Cameras tables of an infos document (``load_infos_document``) read from ``path``
    (its folder locates the sensor files).
    """
    classes = info_classes(doc)
    gt_cols: dict[str, list[Any]] = {}
    tokens, scenes, timestamps, ego_poses = [], [], [], []
    cam_rows: dict[str, list[Any]] = {"token": [], "camera": [], "wh": [], "K": [], "pose": [], "path": []}
    dropped = 0
    try:
        for info in doc["data_list"]:
            token = info["token"]
            ego2global = np.asarray(info["ego2global"], dtype=np.float64)
            lidar2ego = np.asarray(info["lidar_points"]["lidar2ego"], dtype=np.float64)
            lidar2global = ego2global @ lidar2ego
            tokens.append(token)
            lidar_name = Path(info["lidar_points"].get("lidar_path", "")).name
            scenes.append(info.get("scene_token") or lidar_name.split("__")[0])
            timestamps.append(int(round(info["timestamp"] * 1e6)))
            ego_poses.append(ego2global)
            instances = [
                inst
                for inst in info["instances"]
                if 0 <= inst["bbox_label_3d"] < len(classes) and classes[inst["bbox_label_3d"]]
            ]
            dropped += len(info["instances"]) - len(instances)
            boxes = np.asarray([inst["bbox_3d"] for inst in instances], dtype=np.float64).reshape(-1, 7)
            vel = np.asarray([inst["velocity"] for inst in instances], dtype=np.float64).reshape(-1, 2)
            cols: dict[str, Any] = lidar_boxes_to_global(boxes, vel, lidar2global)
            cols["sample_token"] = [token] * len(instances)
            cols["label"] = [classes[inst["bbox_label_3d"]] for inst in instances]
            cols["attribute"] = _instance_attributes(info, boxes)
            cols["num_lidar_pts"] = [int(inst["num_lidar_pts"]) for inst in instances]
            cols["num_radar_pts"] = [int(inst["num_radar_pts"]) for inst in instances]
            for key, values in cols.items():
                gt_cols.setdefault(key, []).extend(values.tolist() if isinstance(values, np.ndarray) else values)
            for camera, image in info["images"].items():
                lidar2cam = np.asarray(image["lidar2cam"], dtype=np.float64)
                cam_rows["token"].append(token)
                cam_rows["camera"].append(camera)
                cam_rows["wh"].append(
                    (image.get("width", NUSCENES_IMAGE_WH[0]), image.get("height", NUSCENES_IMAGE_WH[1]))
                )
                cam_rows["K"].append(np.asarray(image["cam2img"], dtype=np.float64)[:3, :3])
                cam_rows["pose"].append(lidar2global @ np.linalg.inv(lidar2cam))
                cam_rows["path"].append(
                    str(infos_file(path.parent, image.get("img_path_rel", image["img_path"]), camera))
                )
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise LT3DError(f"{path}: sample {len(tokens)} of the infos lacks or mistypes a field ({exc!r})") from None
    provenance = {"tool": "read_infos", "source": str(path)}
    gt = table_from_columns(
        {
            k: np.asarray(v, dtype=object if k in ("sample_token", "label", "attribute") else None)
            for k, v in gt_cols.items()
        },
        TableKind.BOXES3D,
        frame=Frame.GLOBAL,
        taxonomy="nuscenes",
        provenance=(provenance,),
        samples=tuple(tokens),
    )
    frames = frames_table(tokens, scenes, timestamps, np.asarray(ego_poses), provenance)
    cameras = cameras_table(
        cam_rows["token"],
        cam_rows["camera"],
        np.asarray(cam_rows["wh"]),
        np.asarray(cam_rows["K"]),
        np.asarray(cam_rows["pose"]),
        cam_rows["path"],
        provenance,
    )
    return InfosTables(gt=gt, frames=frames, cameras=cameras, dropped_unlabelled=dropped)

"""Typed records of the nuScenes JSON tables, decoded by msgspec.

Each table is decoded straight into small structs holding only the fields the reader uses
(``msgspec.json.decode(..., type=list[Record])``): no per-record dict, the other fields skipped
in C. At v1.0-trainval scale (2.6 M sample_data rows, 1.2 M annotations) ``json.load`` builds a
dict per row, which dominates the load time and memory; the structs take a fraction of both. A
record missing a field the reader needs, or holding the wrong type, is a one-line error naming the
file and the row (``$[i]``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import msgspec

from lt3d.errors import LT3DError

Number = Union[int, float]  # some exports (Lyft's) write integers as floats; the reader truncates
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class Sensor(msgspec.Struct, gc=False):
    token: str
    channel: str
    modality: str


class CalibratedSensor(msgspec.Struct, gc=False):
    token: str
    sensor_token: str
    translation: Vec3
    rotation: Quat
    camera_intrinsic: list[list[float]] = []  # [] for non-camera sensors


class EgoPose(msgspec.Struct, gc=False):
    token: str
    translation: Vec3
    rotation: Quat


class Scene(msgspec.Struct, gc=False):
    token: str
    name: str


class Sample(msgspec.Struct, gc=False):
    token: str
    scene_token: str
    timestamp: Number


class SampleData(msgspec.Struct, gc=False):
    token: str
    sample_token: str
    ego_pose_token: str
    calibrated_sensor_token: str
    timestamp: Number
    is_key_frame: bool
    filename: str
    prev: str
    width: Optional[Number] = None
    height: Optional[Number] = None


class Category(msgspec.Struct, gc=False):
    token: str
    name: str


class Instance(msgspec.Struct, gc=False):
    token: str
    category_token: str


class Attribute(msgspec.Struct, gc=False):
    token: str
    name: str


class SampleAnnotation(msgspec.Struct, gc=False):
    token: str
    sample_token: str
    instance_token: str
    translation: Vec3
    size: Vec3
    rotation: Quat
    prev: str
    next: str
    attribute_tokens: list[str]
    num_lidar_pts: Number = -1
    num_radar_pts: Number = -1
    visibility_token: Optional[str] = None


class AnyRecord(msgspec.Struct, gc=False):
    """A table the reader only requires to exist (``log``, ``visibility``): objects, fields unread."""


RECORDS: dict[str, type] = {
    "sample": Sample, "sample_data": SampleData, "ego_pose": EgoPose, "calibrated_sensor": CalibratedSensor,
    "sensor": Sensor, "sample_annotation": SampleAnnotation, "instance": Instance, "category": Category,
    "attribute": Attribute, "scene": Scene, "log": AnyRecord, "visibility": AnyRecord,
}


def load_table(table_root: Path, name: str) -> list:
    """The records of ``<table_root>/<name>.json`` as ``RECORDS[name]`` structs.

    Raises:
        LT3DError: the file is missing, unreadable, not JSON, or a record lacks a needed field or
            has the wrong type (the message names the file and the row).
    """
    path = table_root / f"{name}.json"
    if not path.is_file():
        raise LT3DError(f"{path}: missing nuScenes table")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LT3DError(f"{path}: not a readable JSON table ({exc})") from None
    try:
        return msgspec.json.decode(data, type=list[RECORDS[name]])
    except msgspec.ValidationError as exc:
        raise LT3DError(f"{path}: not a valid nuScenes {name} table ({exc})") from None
    except msgspec.DecodeError as exc:
        raise LT3DError(f"{path}: not a readable JSON table ({exc})") from None

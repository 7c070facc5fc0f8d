"""Typed records of the nuScenes JSON tables, decoded by msgspec.

Each table is decoded straight into small structs holding only the fields the reader uses
(``msgspec.json.decode(..., type=list[Record])``): no per-record dict, the other fields skipped
in C. At v1.0-trainval scale (2.6 M sample_data rows, 1.2 M annotations) ``json.load`` builds a
dict per row, which dominates the load time and memory; the structs take a fraction of both. A
record missing a field the reader needs, or holding the wrong type, is a one-line error naming the
file and the row (``$[i]``).
"""

from __future__ import annotations

import gc
import itertools
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from lt3d.errors import LT3DError

Number = int | float  # some exports (Lyft's) write integers as floats; the reader truncates
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@contextmanager
def gc_paused() -> Iterator[None]:
    """The cyclic GC off for the block (restored as it was). Decoding millions of JSON records
    creates millions of tracked containers (their tuples and lists), which trigger full
    collections that traverse everything alive; decoded records hold no cycles, so pausing the
    GC loses nothing and saves a third of a trainval load, a fifth of a 1.2 M-box results file.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def token_pool() -> Callable[[list[str]], list[str]]:
    """A converter for ``load_columns`` that returns one string object per distinct value across
    all its calls (the first seen): prev/next tokens name other records, so without it each token
    of a trainval table is held two or three times. Drop the converter when the load is done; its
    pool goes with it.
    """
    pool: dict[str, str] = {}
    return lambda values: list(map(pool.setdefault, values, values))


def stack_floats(rows: Iterable[Sequence[float]], width: int, count: int) -> np.ndarray:
    """(count, width) float64 from ``count`` fixed-length tuples of decoded records: fromiter over
    the flattened values, several times np.array's speed on millions of rows.
    """
    return np.fromiter(itertools.chain.from_iterable(rows), np.float64, count=count * width).reshape(count, width)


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
    width: Number | None = None
    height: Number | None = None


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
    visibility_token: str | None = None


class AnyRecord(msgspec.Struct, gc=False):
    """A table the reader only requires to exist (``log``, ``visibility``): objects, fields unread."""


RECORDS: dict[str, type] = {
    "sample": Sample,
    "sample_data": SampleData,
    "ego_pose": EgoPose,
    "calibrated_sensor": CalibratedSensor,
    "sensor": Sensor,
    "sample_annotation": SampleAnnotation,
    "instance": Instance,
    "category": Category,
    "attribute": Attribute,
    "scene": Scene,
    "log": AnyRecord,
    "visibility": AnyRecord,
}


def load_table(table_root: Path, name: str) -> list[Any]:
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
        return msgspec.json.decode(data, type=list[RECORDS[name]])  # type: ignore[valid-type]
    except msgspec.ValidationError as exc:
        raise LT3DError(f"{path}: not a valid nuScenes {name} table ({exc})") from None
    except msgspec.DecodeError as exc:
        raise LT3DError(f"{path}: not a readable JSON table ({exc})") from None


# 16 MiB of JSON is ~60 k annotation records (~50 MB of Python objects, plus a few copies of the
# bytes) alive at once; larger chunks only raise the peak (64 MiB: ~0.2 GB more at trainval scale).
CHUNK_BYTES = 16 << 20


class _NotChunkable(Exception):
    """A chunk boundary fell inside a string or the layout is unusual: decode the file whole."""


def _record_chunks(path: Path, record: type, chunk_bytes: int) -> Iterator[list[Any]]:
    """The top-level array of ``path`` decoded ``chunk_bytes`` at a time. nuScenes records hold
    no nested objects, so every ``}`` outside a string ends a record: each chunk is cut after its
    last ``}`` and decoded as an array of its own; the separators between chunks are checked, and
    a cut that lands inside a string makes the chunk invalid JSON (raised as ``_NotChunkable``).
    """
    decoder = msgspec.json.Decoder(list[record])  # type: ignore[valid-type]
    with path.open("rb") as fh:
        buf = fh.read(chunk_bytes).lstrip()
        if not buf.startswith(b"["):
            raise _NotChunkable
        buf, first = buf[1:], True
        while True:
            more = fh.read(chunk_bytes)
            data = buf + more
            if not more:
                body = data.rstrip()
                if not body.endswith(b"]"):
                    raise _NotChunkable
                body, buf = body[:-1], b""
            else:
                cut = data.rfind(b"}")
                if cut < 0:
                    buf = data
                    continue
                body, buf = data[: cut + 1], data[cut + 1 :]
            body = body.strip()
            if not first and body:
                if not body.startswith(b","):
                    raise _NotChunkable
                body = body[1:]
            if body or first:
                try:
                    yield decoder.decode(b"[" + body + b"]")
                except (msgspec.DecodeError, msgspec.ValidationError):
                    raise _NotChunkable from None
                first = False
            if not more:
                return


def load_columns(
    table_root: Path, name: str, columns: dict[str, Callable[[list[Any]], object]], chunk_bytes: int = CHUNK_BYTES
) -> dict[str, list[Any]]:
    """Per field of ``RECORDS[name]``, the list of ``columns[field](values of one chunk)``, the
    file decoded a chunk at a time so that only one chunk's records are alive at once (the
    largest tables of v1.0-trainval are a GiB; their records, whole, several GiB). Concatenate
    the parts in order. Errors as ``load_table``; a file the chunking cannot split is decoded whole.
    """
    path = table_root / f"{name}.json"
    if not path.is_file():
        raise LT3DError(f"{path}: missing nuScenes table")
    parts: dict[str, list[Any]] = {field: [] for field in columns}
    try:
        for records in _record_chunks(path, RECORDS[name], chunk_bytes):
            for field, convert in columns.items():
                parts[field].append(convert([getattr(r, field) for r in records]))
    except _NotChunkable:
        records = load_table(table_root, name)  # names the real problem, with the right row
        parts = {field: [convert([getattr(r, field) for r in records])] for field, convert in columns.items()}
    except OSError as exc:
        raise LT3DError(f"{path}: not a readable JSON table ({exc})") from None
    return parts

"""A nuScenes-format dataset reader without nuscenes-devkit.

Reads ``<dataroot>/<version>/*.json`` into columnar arrays indexed by token (no per-record Python
objects are kept after loading, so v1.0-trainval fits a 24 GiB machine) and loads sensor data
lazily. Serves real nuScenes and the synthetic world of ``lt3d.data.synth`` alike.

Frames: nuScenes ``global`` (map) frame; ``ego_pose`` maps ego -> global; ``calibrated_sensor``
maps sensor -> ego. The ``.pcd.bin`` files hold x, y, z, intensity, ring (N x 5 float32);
``lidar_points`` returns x, y, z, intensity, **time lag** (s): the fifth column is replaced by the
sweep's age relative to the keyframe, the CenterPoint input.

Multi-sweep aggregation follows the ``prev`` chain of LIDAR_TOP sample_data but never crosses into
the previous keyframe: on real nuScenes (20 Hz LiDAR, 2 Hz keyframes) the 10 sweeps CenterPoint
uses lie within one keyframe interval, and on a world written with fewer sweeps per keyframe
(``lt3d-fuse synth --sweeps 2``) ``nsweeps`` is capped at what the world has instead of silently
chaining into earlier keyframes (lags 0, 0.05, 0.5, 0.55, ...).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from lt3d.data.frames import cameras_table, frames_table, pose_matrix
from lt3d.data.nuscenes_records import gc_paused, load_columns, load_table, stack_floats, token_pool
from lt3d.errors import LT3DError, summarise_items
from lt3d.geometry import quat_to_yaw, wrap_angle
from lt3d.tables.gt_dir import GTDir
from lt3d.tables.schema import QUAT_WXYZ_COLS, Frame, TableKind
from lt3d.tables.table import Table, table_from_columns
from lt3d.taxonomy import Taxonomy, load_taxonomy

# Read a chunk at a time (``load_columns``): the tables of millions of rows.
CHUNKED_TABLES = ("sample_data", "sample_annotation")
TABLES = (
    "sample",
    "sample_data",
    "ego_pose",
    "calibrated_sensor",
    "sensor",
    "sample_annotation",
    "instance",
    "category",
    "attribute",
    "scene",
    "log",
    "visibility",
)
CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
LIDAR = "LIDAR_TOP"
SYNTH_SPLIT_FILE = "splits.json"
MAX_TIME_DIFF_S = 1.5  # the devkit's box_velocity window
POINT_RECORD_BYTES = 20  # a .pcd.bin point: x, y, z, intensity, ring index as float32
MIN_SWEEP_POINTS = 1000  # below any spinning LiDAR's sweep (nuScenes: ~34k; the synthetic world: ~20k)


def official_splits() -> dict[str, list[str]]:
    """The official nuScenes scene lists (train, val, test, mini_train, mini_val)."""
    result: dict[str, list[str]] = json.loads(resources.files("lt3d.data").joinpath("nuscenes_splits.json").read_text())
    return result


class _Index:
    """token -> row index for one table."""

    def __init__(self, tokens: list[str]):
        self.tokens = tokens
        self.index = dict(zip(tokens, range(len(tokens))))  # C-level loops: millions of rows at trainval scale

    def __call__(self, token: str) -> int:
        return self.index.get(token, -1) if token else -1

    def many(self, tokens: list[str]) -> np.ndarray:
        """Row of each token, -1 for an empty or unknown one (no token is ``""``)."""
        return np.fromiter(map(self.index.get, tokens, itertools.repeat(-1)), dtype=np.int64, count=len(tokens))


@dataclass(frozen=True)
class LidarBoxes:
    """GT boxes of one sample in a LiDAR frame.

    Attributes:
        labels: (M,) int64 class indices in the taxonomy's class order.
        boxes: (M,9) float32 x, y, z (box centre, m), length, width, height (m), yaw (rad, about
            +z from +x), vx, vy (m/s, NaN unknown).
        num_lidar_pts: (M,) annotated LiDAR point counts (-1 unknown).
    """

    labels: np.ndarray
    boxes: np.ndarray
    num_lidar_pts: np.ndarray


@dataclass(frozen=True)
class CameraRecord:
    channel: str
    image_path: Path
    intrinsic: np.ndarray  # (3,3)
    cam2global: np.ndarray  # (4,4)
    width: int
    height: int


class NuScenesDataset:
    """Columnar view of a nuScenes-format dataset.

    Args:
        dataroot: folder holding ``<version>/`` and the sensor files (``samples/``, ``sweeps/``).
        version: e.g. ``v1.0-trainval``, ``v1.0-mini``.
    """

    def __init__(self, dataroot: str | Path, version: str):
        self.dataroot = Path(dataroot)
        self.version = version
        table_root = self.dataroot / version
        if not table_root.is_dir():
            raise LT3DError(f"{table_root}: no such folder (dataroot {dataroot}, version {version})")
        # sample_annotation, the largest table by far, is read in chunks (``load_columns``) once
        # the tables it refers to are indexed.
        with gc_paused():  # millions of decoded records (see gc_paused)
            raw = {name: load_table(table_root, name) for name in TABLES if name not in CHUNKED_TABLES}
            cat_name = {c.token: c.name for c in raw["category"]}
            attr_name = {a.token: a.name for a in raw["attribute"]}
            instances = raw["instance"]
            self._build(raw, table_root)
            del raw  # the other tables' records go before the annotations are decoded
            self._build_annotations(table_root, instances, cat_name, attr_name)

    def _build(self, raw: dict[str, list[Any]], table_root: Path) -> None:
        """Columnar arrays from the decoded records (``lt3d.data.nuscenes_records``); sample_data
        (2.6 M rows in v1.0-trainval) read a chunk at a time once the tables it refers to are indexed.
        """
        sensors = raw["sensor"]
        sensor_channel = {s.token: s.channel for s in sensors}
        sensor_modality = {s.token: s.modality for s in sensors}
        cs = raw["calibrated_sensor"]
        self.cs = _Index([c.token for c in cs])
        self.cs_channel = [sensor_channel[c.sensor_token] for c in cs]
        self.cs_modality = [sensor_modality[c.sensor_token] for c in cs]
        self.cs_pose = pose_matrix(
            np.array([c.translation for c in cs], dtype=np.float64).reshape(-1, 3),
            np.array([c.rotation for c in cs], dtype=np.float64).reshape(-1, 4),
        )
        self.cs_intrinsic = [
            np.asarray(c.camera_intrinsic, dtype=np.float64) if c.camera_intrinsic else None for c in cs
        ]
        ego = raw["ego_pose"]
        self.ego = _Index([e.token for e in ego])
        self.ego_pose = pose_matrix(
            stack_floats((e.translation for e in ego), 3, len(ego)),
            stack_floats((e.rotation for e in ego), 4, len(ego)),
        )
        scenes = raw["scene"]
        self.scene = _Index([s.token for s in scenes])
        self.scene_name = [s.name for s in scenes]
        samples = raw["sample"]
        self.sample = _Index([s.token for s in samples])
        self.sample_scene = self.scene.many([s.scene_token for s in samples])
        self.sample_timestamp = np.fromiter((s.timestamp for s in samples), dtype=np.int64, count=len(samples))
        shared = token_pool()

        def ints(values: list[Any]) -> np.ndarray:
            return np.fromiter((v or 0 for v in values), dtype=np.int64, count=len(values))

        sd = load_columns(
            table_root,
            "sample_data",
            {
                "token": shared,
                "sample_token": self.sample.many,
                "ego_pose_token": self.ego.many,
                "calibrated_sensor_token": self.cs.many,
                "timestamp": ints,
                "is_key_frame": lambda v: np.fromiter(v, dtype=bool, count=len(v)),
                "filename": list,
                "prev": shared,
                "width": ints,
                "height": ints,
            },
        )
        del shared  # and its pool
        self.sd = _Index([t for part in sd.pop("token") for t in part])
        self.sd_sample = np.concatenate(sd.pop("sample_token"))
        self.sd_ego = np.concatenate(sd.pop("ego_pose_token"))
        self.sd_cs = np.concatenate(sd.pop("calibrated_sensor_token"))
        self.sd_timestamp = np.concatenate(sd.pop("timestamp"))
        self.sd_key = np.concatenate(sd.pop("is_key_frame"))
        self.sd_filename = [f for part in sd.pop("filename") for f in part]
        self.sd_prev = self.sd.many([t for part in sd.pop("prev") for t in part])
        self.sd_wh = np.stack([np.concatenate(sd.pop("width")), np.concatenate(sd.pop("height"))], axis=1)
        channel = np.array(self.cs_channel, dtype=object)[self.sd_cs] if len(self.sd_cs) else np.zeros(0, dtype=object)
        # Keyframe sample_data per (sample, channel), as the devkit's sample['data'].
        self.keyframe: dict[str, np.ndarray] = {}
        for ch in (LIDAR, *CAMERAS):
            rows = np.flatnonzero(self.sd_key & (channel == ch))
            table = np.full(len(samples), -1, np.int64)
            table[self.sd_sample[rows]] = rows
            self.keyframe[ch] = table

    def _build_annotations(
        self, table_root: Path, instances: list[Any], cat_name: dict[str, str], attr_name: dict[str, str]
    ) -> None:
        """The instance index and the annotation columns, the annotations a chunk of records at a
        time (only the columns stay).
        """
        self.instance = _Index([i.token for i in instances])
        instance_category = np.array([cat_name[i.category_token] for i in instances], dtype=object)

        def attribute(values: list[list[str]]) -> np.ndarray:  # None marks more than one (refused below)
            return np.array([None if len(v) > 1 else attr_name[v[0]] if v else "" for v in values], dtype=object)

        def ints(values: list[Any]) -> np.ndarray:
            return np.fromiter(values, dtype=np.int64, count=len(values))

        def floats(width: int) -> Callable[[list[Any]], np.ndarray]:
            return lambda values: stack_floats(values, width, len(values))

        # Every prev/next token is also some record's token: the 2 x 1.9 M prev/next strings of
        # trainval are then not held twice.
        shared = token_pool()
        cols = load_columns(
            table_root,
            "sample_annotation",
            {
                "token": shared,
                "sample_token": self.sample.many,
                "instance_token": self.instance.many,
                "translation": floats(3),
                "size": floats(3),
                "rotation": floats(4),
                "prev": shared,
                "next": shared,
                "num_lidar_pts": ints,
                "num_radar_pts": ints,
                "visibility_token": lambda v: np.array([t or "" for t in v], dtype=object),
                "attribute_tokens": attribute,
            },
        )
        del shared  # and its pool

        # Each field's parts are dropped as soon as they are joined (cols.pop): at trainval scale
        # holding every part beside every joined column doubled ~0.5 GB at the end of the load.
        def joined(field: str) -> np.ndarray:
            return np.concatenate(cols.pop(field))

        def flat(field: str) -> list[Any]:
            return [t for part in cols.pop(field) for t in part]

        # load_columns gives every field at least one part (an empty table: one empty part).
        tokens = flat("token")
        self.ann_attribute = joined("attribute_tokens")
        multi = np.flatnonzero(np.equal(self.ann_attribute, None))  # type: ignore[call-overload]
        if len(multi):
            raise LT3DError(
                f"{table_root / 'sample_annotation.json'}: {len(multi)} annotation(s) have more than one "
                f"attribute: {summarise_items([tokens[i] for i in multi])}"
            )
        self.ann = _Index(tokens)
        self.ann_sample = joined("sample_token")
        self.ann_instance = joined("instance_token")
        self.ann_category = instance_category[self.ann_instance]
        self.ann_translation = joined("translation")
        self.ann_size_wlh = joined("size")
        self.ann_rotation = joined("rotation")
        self.ann_prev = self.ann.many(flat("prev"))
        self.ann_next = self.ann.many(flat("next"))
        self.ann_num_lidar = joined("num_lidar_pts")
        self.ann_num_radar = joined("num_radar_pts")
        self.ann_visibility = joined("visibility_token")

    # --- samples and splits -------------------------------------------------------------------
    @property
    def num_samples(self) -> int:
        return len(self.sample.tokens)

    def split_samples(self, split: str) -> list[str]:
        """Sample tokens of a split, in ``sample.json`` order.

        ``split``: an official split (train, val, test, mini_train, mini_val), ``all``, a split of
        the dataset's own ``splits.json`` (the synthetic world writes one), or a file listing scene
        names (one per line, or a JSON list).
        """
        scenes, from_file = self._split_scenes(split)
        try:
            return self.scene_samples(scenes, strict=from_file)
        except LT3DError as exc:
            raise LT3DError(f"{split}: {exc}" if from_file else str(exc)) from None

    def scene_samples(self, scenes: set[str] | list[str], *, strict: bool = True) -> list[str]:
        """Sample tokens of the named scenes, in ``sample.json`` order.

        An unknown name is an error when ``strict`` (a user's scene list: a typo must not shrink
        the split silently); otherwise only when no name is known (an official split names all
        850 scenes, of which a copy such as v1.0-mini holds a few).
        """
        scenes = set(scenes)
        unknown = sorted(scenes - set(self.scene_name))
        if unknown and (strict or len(unknown) == len(scenes)):
            which = "none" if len(unknown) == len(scenes) else f"{len(unknown)}"
            raise LT3DError(
                f"{which} of the {len(scenes)} scene(s) asked for {'is' if which == 'none' else 'are not'} "
                f"in {self.dataroot}: {summarise_items(unknown)}"
            )
        wanted = np.array([name in scenes for name in self.scene_name])
        return [t for t, s in zip(self.sample.tokens, self.sample_scene) if s >= 0 and wanted[s]]

    def split_scenes(self, split: str) -> set[str]:
        """The scene names of a split (see ``split_samples``)."""
        return self._split_scenes(split)[0]

    def _split_scenes(self, split: str) -> tuple[set[str], bool]:
        """(scene names, whether they came from a user's scene-list file)."""
        if split == "all":
            return set(self.scene_name), False
        own = self.dataroot / SYNTH_SPLIT_FILE
        if own.is_file():
            spec = json.loads(own.read_text())
            if split in spec:
                return set(spec[split]), False
        official = official_splits()
        if split in official and split != "source":
            return set(official[split]), False
        path = Path(split)
        if path.is_file():
            try:
                text = path.read_text()
                names = json.loads(text) if text.lstrip().startswith("[") else text.split()
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise LT3DError(f"{path}: not a readable scene list ({exc})") from None
            if not all(isinstance(n, str) for n in names):
                raise LT3DError(f"{path}: a scene list holds scene names (strings)")
            return set(names), True
        raise LT3DError(
            f"unknown split '{split}': not train/val/test/mini_train/mini_val/all, not in "
            f"{own.name}, and not a scene-list file"
        )

    # --- sensor data ---------------------------------------------------------------------------
    def sd_pose_global(self, sd_index: int) -> np.ndarray:
        """(4,4) sensor -> global at that sample_data's timestamp."""
        result: np.ndarray = self.ego_pose[self.sd_ego[sd_index]] @ self.cs_pose[self.sd_cs[sd_index]]
        return result

    def _read_points(self, sd_index: int) -> np.ndarray:
        path = self.dataroot / self.sd_filename[sd_index]
        try:
            size = path.stat().st_size
            points = np.fromfile(path, dtype=np.float32)
        except OSError as exc:
            raise LT3DError(f"{path}: not a readable N x 5 float32 point cloud ({exc.strerror or exc})") from None
        # np.fromfile drops a partial record without a word: a cut file would read as a small cloud.
        if size % POINT_RECORD_BYTES:
            raise LT3DError(
                f"{path}: {size} bytes is not a whole number of {POINT_RECORD_BYTES}-byte point records "
                "(x, y, z, intensity, ring as float32): truncated?"
            )
        if size < MIN_SWEEP_POINTS * POINT_RECORD_BYTES:
            raise LT3DError(
                f"{path}: only {size // POINT_RECORD_BYTES} points (a LIDAR_TOP sweep holds thousands): truncated?"
            )
        return points.reshape(-1, 5)

    def lidar_points(self, sample_token: str, nsweeps: int = 10) -> np.ndarray:
        """Keyframe + previous sweeps in the keyframe's LIDAR_TOP frame.

        Returns:
            (N,5) float32: x, y, z (m, keyframe LIDAR_TOP frame), intensity, time lag (s, >= 0:
            keyframe time minus sweep time). The CenterPoint input with ``nsweeps=10``.
        """
        s = self.sample(sample_token)
        if s < 0:
            raise LT3DError(f"unknown sample token {sample_token}")
        key = int(self.keyframe[LIDAR][s])
        if key < 0:
            raise LT3DError(f"sample {sample_token} has no {LIDAR} keyframe")
        global_to_key = np.linalg.inv(self.sd_pose_global(key))
        out, sd = [], key
        for _ in range(max(1, nsweeps)):
            if sd < 0 or (sd != key and self.sd_key[sd]):
                break  # no earlier sweep, or the previous keyframe: stay within one keyframe interval
            pts = self._read_points(sd)
            transform = global_to_key @ self.sd_pose_global(sd)
            xyz = pts[:, :3].astype(np.float64) @ transform[:3, :3].T + transform[:3, 3]
            lag = np.full(len(pts), (self.sd_timestamp[key] - self.sd_timestamp[sd]) * 1e-6)
            out.append(np.column_stack([xyz, pts[:, 3], lag]).astype(np.float32))
            sd = int(self.sd_prev[sd])
        return np.concatenate(out, axis=0)

    def sweeps_available(self, sample_token: str) -> int:
        """How many sweeps ``lidar_points`` can aggregate for this sample (keyframe included)."""
        sd, count = int(self.keyframe[LIDAR][self.sample(sample_token)]), 0
        while sd >= 0 and (count == 0 or not self.sd_key[sd]):
            count += 1
            sd = int(self.sd_prev[sd])
        return count

    def lidar_to_global(self, sample_token: str) -> np.ndarray:
        """(4,4) keyframe LIDAR_TOP -> global pose of a sample (the frame ``lidar_points`` uses)."""
        s = self.sample(sample_token)
        key = int(self.keyframe[LIDAR][s]) if s >= 0 else -1
        if key < 0:
            raise LT3DError(f"sample {sample_token} has no {LIDAR} keyframe")
        return self.sd_pose_global(key)

    def gt_boxes_lidar(self, sample_token: str, taxonomy: Taxonomy) -> LidarBoxes:
        """A sample's GT boxes in its keyframe LIDAR_TOP frame, labelled in ``taxonomy``.

        Annotations whose raw category the taxonomy drops are left out. Yaw is the heading in the
        LiDAR frame's xy plane; velocity (m/s) is rotated into the LiDAR frame (NaN when unknown).
        """
        s = self.sample(sample_token)
        if s < 0:
            raise LT3DError(f"unknown sample token {sample_token}")
        rows = self._sample_annotations[s]
        labels = np.array([taxonomy.category_map.get(c, "") for c in self.ann_category[rows]], dtype=object)
        rows = rows[labels != ""]
        global_to_lidar = np.linalg.inv(self.lidar_to_global(sample_token))
        rot, trans = global_to_lidar[:3, :3], global_to_lidar[:3, 3]
        centers = self.ann_translation[rows] @ rot.T + trans
        yaw = quat_to_yaw(self.ann_rotation[rows]) + np.arctan2(rot[1, 0], rot[0, 0]) if len(rows) else np.zeros(0)
        vel = self.ann_velocity[rows]
        vel_lidar = np.column_stack([vel, np.zeros(len(rows))]) @ rot.T if len(rows) else np.zeros((0, 3))
        lwh = self.ann_size_wlh[rows][:, [1, 0, 2]]
        return LidarBoxes(
            labels=np.array([taxonomy.index(x) for x in labels[labels != ""]], dtype=np.int64),
            boxes=np.column_stack([centers, lwh, wrap_angle(yaw), vel_lidar[:, :2]]).astype(np.float32),
            num_lidar_pts=self.ann_num_lidar[rows].copy(),
        )

    @cached_property
    def _sample_annotations(self) -> list[np.ndarray]:
        order = np.argsort(self.ann_sample, kind="stable")
        bounds = np.searchsorted(self.ann_sample[order], np.arange(self.num_samples + 1))
        return [order[bounds[i] : bounds[i + 1]] for i in range(self.num_samples)]

    def cameras(self, sample_token: str) -> list[CameraRecord]:
        s = self.sample(sample_token)
        records = []
        for ch in CAMERAS:
            sd = int(self.keyframe[ch][s]) if s >= 0 else -1
            if sd < 0:
                continue
            records.append(
                CameraRecord(
                    ch,
                    self.dataroot / self.sd_filename[sd],
                    self.cs_intrinsic[self.sd_cs[sd]],
                    self.sd_pose_global(sd),
                    int(self.sd_wh[sd, 0]),
                    int(self.sd_wh[sd, 1]),
                )
            )
        return records

    # --- ground truth --------------------------------------------------------------------------
    @cached_property
    def ann_velocity(self) -> np.ndarray:
        """(A,2) velocity per annotation, m/s, as the devkit's ``box_velocity`` (NaN if unknown);
        kept for the per-sample readers, which come back to every annotation.
        """
        return self.annotation_velocity(np.arange(len(self.ann.tokens)))

    def annotation_velocity(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows),2) velocity of the annotations ``rows``, m/s, as ``ann_velocity``: a split's
        export computes only its own rows (trainval's 1.9 M rows would cost ~0.3 GiB of temporaries).
        """
        prev, next_ = self.ann_prev[rows], self.ann_next[rows]
        has_prev, has_next = prev >= 0, next_ >= 0
        first = np.where(has_prev, prev, rows)
        last = np.where(has_next, next_, rows)
        diff = self.ann_translation[last] - self.ann_translation[first]
        ts_first, ts_last = (self.sample_timestamp[self.ann_sample[a]].astype(np.float64) for a in (first, last))
        time_diff = 1e-6 * ts_last - 1e-6 * ts_first
        max_diff = np.where(has_prev & has_next, 2 * MAX_TIME_DIFF_S, MAX_TIME_DIFF_S)
        valid = (has_prev | has_next) & (time_diff <= max_diff)
        with np.errstate(divide="ignore", invalid="ignore"):
            vel = diff[:, :2] / time_diff[:, None]
        vel[~valid] = np.nan
        result: np.ndarray = vel
        return result

    def split_gt(self, split: str, taxonomy: Taxonomy | str = "nuscenes-lt3d") -> GTDir:
        """``gt_tables`` of a split's samples; a split without samples is an error naming it."""
        samples = self.split_samples(split)
        if not samples:
            raise LT3DError(f"split '{split}' has no samples in {self.dataroot} ({self.version})")
        return self.gt_tables(samples, taxonomy)

    def gt_tables(self, sample_tokens: list[str], taxonomy: Taxonomy | str = "nuscenes-lt3d") -> GTDir:
        """GT Boxes3D (global frame), Frames, Cameras and bike racks of the given samples (no 2D
        GT: ``lt3d.data.gt2d.project_gt_2d`` derives it from GT and cameras).
        """
        tax = load_taxonomy(taxonomy) if isinstance(taxonomy, str) else taxonomy
        s_idx = self.sample.many(sample_tokens)
        if (s_idx < 0).any():
            bad = [t for t, i in zip(sample_tokens, s_idx) if i < 0]
            raise LT3DError(f"{len(bad)} unknown sample token(s): {summarise_items(bad)}")
        wanted = np.zeros(self.num_samples, dtype=bool)
        wanted[s_idx] = True
        # Annotation order: sample by sample (in the requested order), then sample_annotation.json order.
        rank = np.full(self.num_samples, -1, np.int64)
        rank[s_idx] = np.arange(len(s_idx))
        in_split = np.flatnonzero(wanted[self.ann_sample])
        in_split = in_split[np.argsort(rank[self.ann_sample[in_split]], kind="stable")]
        labels = np.array([tax.category_map.get(c, "") for c in self.ann_category[in_split]], dtype=object)
        racks = in_split[self.ann_category[in_split] == (tax.bike_rack_category or "static_object.bicycle_rack")]
        rows = in_split[labels != ""]
        if len(in_split) and not len(rows):
            seen = sorted(set(self.ann_category[in_split]))
            raise LT3DError(
                f"taxonomy '{tax.name}' maps none of the {len(in_split)} annotations of {self.dataroot} "
                f"(categories {summarise_items(seen, 3)}): it has no category map for this dataset"
            )
        samples = tuple(sample_tokens)
        gt = self._boxes(
            rows, np.array([tax.category_map[c] for c in self.ann_category[rows]], dtype=object), tax.name, samples
        )
        bike_racks = self._boxes(racks, np.full(len(racks), "bicycle_rack", dtype=object), None, samples)
        return GTDir(gt, self._frames(s_idx, sample_tokens), self._cameras(s_idx), bike_racks)

    def _boxes(self, rows: np.ndarray, labels: np.ndarray, taxonomy: str | None, samples: tuple[str, ...]) -> Table:
        rot = self.ann_rotation[rows]
        vel = self.annotation_velocity(rows)
        cols = {
            "sample_token": np.asarray(self.sample.tokens, dtype=object)[self.ann_sample[rows]],
            "label": labels,
            "x": self.ann_translation[rows, 0],
            "y": self.ann_translation[rows, 1],
            "z": self.ann_translation[rows, 2],
            "length": self.ann_size_wlh[rows, 1],
            "width": self.ann_size_wlh[rows, 0],
            "height": self.ann_size_wlh[rows, 2],
            "yaw": quat_to_yaw(rot) if len(rows) else np.zeros(0),
            "vx": vel[:, 0],
            "vy": vel[:, 1],
            **{c: rot[:, i] for i, c in enumerate(QUAT_WXYZ_COLS)},
            "attribute": np.array([a or None for a in self.ann_attribute[rows]], dtype=object),
            "num_lidar_pts": self.ann_num_lidar[rows].astype(np.int32),
            "num_radar_pts": self.ann_num_radar[rows].astype(np.int32),
            "instance": np.asarray(self.instance.tokens, dtype=object)[self.ann_instance[rows]],
            "category": self.ann_category[rows],
            "annotation": np.asarray(self.ann.tokens, dtype=object)[rows],
            "visibility": self.ann_visibility[rows],
        }
        provenance = ({"tool": "gt", "dataroot": str(self.dataroot), "version": self.version},)
        return table_from_columns(
            cols, TableKind.BOXES3D, frame=Frame.GLOBAL, taxonomy=taxonomy, provenance=provenance, samples=samples
        )

    def _frames(self, s_idx: np.ndarray, sample_tokens: list[str]) -> Table:
        lidar = self.keyframe[LIDAR][s_idx]
        if (lidar < 0).any():
            bad = [t for t, i in zip(sample_tokens, lidar) if i < 0]
            raise LT3DError(f"{len(bad)} sample(s) have no {LIDAR} keyframe: {summarise_items(bad)}")
        poses = self.ego_pose[self.sd_ego[lidar]]
        scenes = [self.scene_name[i] for i in self.sample_scene[s_idx]]
        return frames_table(
            list(sample_tokens),
            scenes,
            list(self.sample_timestamp[s_idx]),
            poses,
            {"tool": "gt", "dataroot": str(self.dataroot), "version": self.version},
        )

    def _cameras(self, s_idx: np.ndarray) -> Table:
        tokens, names, wh, intr, poses, paths = [], [], [], [], [], []
        for s in s_idx:
            for ch in CAMERAS:
                sd = int(self.keyframe[ch][s])
                if sd < 0:
                    continue
                tokens.append(self.sample.tokens[s])
                names.append(ch)
                wh.append(self.sd_wh[sd])
                intr.append(self.cs_intrinsic[self.sd_cs[sd]])
                poses.append(self.sd_pose_global(sd))
                paths.append(str(self.dataroot / self.sd_filename[sd]))
        return cameras_table(
            tokens,
            names,
            np.asarray(wh).reshape(-1, 2),
            np.asarray(intr).reshape(-1, 3, 3),
            np.asarray(poses).reshape(-1, 4, 4),
            paths,
            {"tool": "gt", "dataroot": str(self.dataroot), "version": self.version},
        )

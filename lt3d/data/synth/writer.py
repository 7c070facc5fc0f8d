"""Writing the synthetic world as a nuScenes-format dataset (tables + sensor files)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lt3d.data.nuscenes import official_splits
from lt3d.data.synth.camera import render, write_jpeg
from lt3d.data.synth.config import ATTRIBUTES, NUSCENES_CATEGORIES, VISIBILITY_LEVELS, SynthConfig
from lt3d.data.synth.lidar import beam_directions, cast, expected_point_counts
from lt3d.data.synth.rig import CAMERAS, IMAGE_WH, LIDAR_TO_EGO_R, LIDAR_TO_EGO_T, cam_to_ego
from lt3d.data.synth.world import ANNOTATION_RANGE_M, Scene, make_scene
from lt3d.errors import LT3DError
from lt3d.geometry import matrix_to_quat, points_in_boxes
from lt3d.parallel import fork_pool

SWEEP_DT_S = 0.05  # 20 Hz LiDAR
KEYFRAME_EVERY = 10  # 2 Hz keyframes
BASE_TIMESTAMP_US = 1_533_000_000_000_000


def token(seed: int, *parts: object) -> str:
    return hashlib.md5("|".join(map(str, (seed, *parts))).encode()).hexdigest()


def ego_matrix(position: np.ndarray, yaw: float) -> np.ndarray:
    pose = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = position
    return pose


def split_name_pools() -> dict[str, list[str]]:
    """The scene names each split draws from, in order: a name's split is its official one
    (train, val or test), so that no scene is val in one world and train in another. Mini names
    come first (the devkit's ``mini_val`` split applies to a mini-size world).
    """
    official = official_splits()
    mini = official["mini_val"] + official["mini_train"]
    pools = {}
    for split in ("train", "val"):
        members = set(official[split])
        first = [n for n in mini if n in members]
        taken = set(first)
        pools[split] = first + [n for n in official[split] if n not in taken]
    excluded = set(mini)
    pools["test"] = [n for n in official["test"] if n not in excluded]
    return pools


def scene_names(cfg: SynthConfig) -> dict[str, list[str]]:
    """Scene names per split (train, val, test), from the official lists (``split_name_pools``):
    a world of any size with the same seed names, splits and draws each scene the same way.
    """
    try:
        sizes = dict(zip(("train", "val", "test"), cfg.split_sizes()))
    except ValueError as exc:
        raise LT3DError(f"synth: {exc}") from None
    if sum(sizes.values()) != cfg.scenes or min(sizes.values()) < 0 or sizes["train"] < 1:
        raise LT3DError(
            f"synth: splits {tuple(sizes.values())} must be >= 0 with >= 1 train scene and sum to `scenes={cfg.scenes}`"
        )
    pools = split_name_pools()
    for split, n in sizes.items():
        if n > len(pools[split]):
            raise LT3DError(f"synth: at most {len(pools[split])} {split} scenes (official scene names)")
    return {split: pools[split][:n] for split, n in sizes.items()}


def scene_number(name: str) -> int:
    """The number of an official scene name (``scene-0103`` -> 103): with the seed, it draws the
    scene's content, so content depends on the name, never on its place in a world.
    """
    try:
        return int(name.rsplit("-", 1)[1])
    except (IndexError, ValueError):
        raise LT3DError(f"synth: scene name {name!r} is not of the form scene-NNNN") from None


def sweep_indices(samples_per_scene: int, sweeps: int) -> list[int]:
    """20 Hz sweep indices written: every keyframe (each 10th) and the ``sweeps - 1`` before it."""
    keys = [k * KEYFRAME_EVERY for k in range(samples_per_scene)]
    return sorted({key - d for key in keys for d in range(sweeps)})


def _pose_row(tok: str, ts: int, pose: np.ndarray) -> dict[str, Any]:
    return {
        "token": tok,
        "timestamp": ts,
        "translation": pose[:3, 3].tolist(),
        "rotation": matrix_to_quat(pose[None, :3, :3])[0].tolist(),
    }


class _SceneWriter:
    """Writes one scene's sensor files and collects its table rows (deterministic per scene)."""

    def __init__(self, cfg: SynthConfig, index: int, name: str, out_dir: Path):
        self.cfg, self.index, self.name, self.out = cfg, index, name, out_dir
        self.seed = cfg.seed
        number = scene_number(name)
        self.scene = make_scene(cfg, number, name)
        self.rng = np.random.default_rng([cfg.seed, number, 1])
        self.dirs = beam_directions(cfg.beams, cfg.azimuth_steps)
        self.rows: dict[str, list[Any]] = {
            k: []
            for k in (
                "scene",
                "log",
                "sample",
                "sample_data",
                "ego_pose",
                "calibrated_sensor",
                "sample_annotation",
                "instance",
            )
        }
        self.t0_us = BASE_TIMESTAMP_US + number * 100_000_000
        inst = self.scene.instances
        self.lwh = np.array([o.lwh for o in inst]).reshape(-1, 3)
        self.yaw = np.array([o.yaw + self.scene.theta for o in inst])
        self.reflectivity = np.array([o.reflectivity for o in inst] + [0.0])
        self.key_counts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._calibration()

    def tok(self, *parts: object) -> str:
        return token(self.seed, *parts)

    def _calibration(self) -> None:
        self.lidar_cs = self.tok("cs", self.name, "LIDAR_TOP")
        self.rows["calibrated_sensor"].append(
            {
                "token": self.lidar_cs,
                "sensor_token": self.tok("sensor", "LIDAR_TOP"),
                "translation": LIDAR_TO_EGO_T.tolist(),
                "rotation": matrix_to_quat(LIDAR_TO_EGO_R[None])[0].tolist(),
                "camera_intrinsic": [],
            }
        )
        self.lidar_pose = np.eye(4)
        self.lidar_pose[:3, :3], self.lidar_pose[:3, 3] = LIDAR_TO_EGO_R, LIDAR_TO_EGO_T
        scale = self.cfg.image_scale
        self.width, self.height = int(round(IMAGE_WH[0] * scale)), int(round(IMAGE_WH[1] * scale))
        self.cameras = {}
        for cam, yaw_deg, focal, pos in CAMERAS:
            pose = cam_to_ego(yaw_deg, pos)
            K = np.array([[focal * scale, 0, self.width / 2], [0, focal * scale, self.height / 2], [0, 0, 1]])
            self.cameras[cam] = (self.tok("cs", self.name, cam), pose, K)
            self.rows["calibrated_sensor"].append(
                {
                    "token": self.cameras[cam][0],
                    "sensor_token": self.tok("sensor", cam),
                    "translation": pose[:3, 3].tolist(),
                    "rotation": matrix_to_quat(pose[None, :3, :3])[0].tolist(),
                    "camera_intrinsic": K.tolist(),
                }
            )

    def write_sweep(self, j: int) -> dict[str, Any]:
        """Cast, write and index LiDAR sweep ``j`` (keyframes also get their camera images)."""
        t = j * SWEEP_DT_S
        ts = self.t0_us + int(round(t * 1e6))
        ego_pos, ego_yaw = self.scene.ego(t)
        ego = ego_matrix(ego_pos, ego_yaw)
        sensor = ego @ self.lidar_pose
        centers = self.scene.to_global(np.array([o.position(t) for o in self.scene.instances]).reshape(-1, 3))
        is_key = j >= 0 and j % KEYFRAME_EVERY == 0
        filename = f"{'samples' if is_key else 'sweeps'}/LIDAR_TOP/{self.name}__LIDAR_TOP__{ts}.pcd.bin"
        ego_tok = self.tok("ego", self.name, "LIDAR_TOP", j)
        self.rows["ego_pose"].append(_pose_row(ego_tok, ts, ego))
        if self.cfg.tables_only:
            # No rays: unoccluded point counts from the boxes' angular extents (a tables-only world
            # is for scale benchmarks; its num_lidar_pts are estimates, every box fully visible).
            # Only keyframes are visited (run() passes one sweep per sample).
            counts = expected_point_counts(
                sensor[:3, 3], centers, self.lwh, self.yaw, self.cfg.beams, self.cfg.azimuth_steps, self.cfg.dropout
            )
            self.key_counts[j // KEYFRAME_EVERY] = (counts, counts)
            self._render_cameras(j, j // KEYFRAME_EVERY, ts, ego, ego_pos, centers)
        else:
            points, hit_box, ray, free = cast(
                sensor[:3, 3],
                ego_yaw,
                self.dirs,
                centers,
                self.lwh,
                self.yaw,
                self.rng,
                self.cfg.range_noise_m,
                self.cfg.dropout,
            )
            local = (points - sensor[:3, 3]) @ sensor[:3, :3]
            intensity = np.where(hit_box >= 0, self.reflectivity[hit_box], self.rng.uniform(2, 12, len(hit_box)))
            intensity = intensity + self.rng.normal(0, 3, len(hit_box))
            cloud = np.column_stack([local, np.clip(intensity, 0, 255), ray // self.cfg.azimuth_steps])
            (self.out / filename).parent.mkdir(parents=True, exist_ok=True)
            cloud.astype(np.float32).tofile(self.out / filename)
            if is_key:
                key = j // KEYFRAME_EVERY
                # num_lidar_pts as an annotator counts it: returned points inside the annotated box.
                counts = (
                    points_in_boxes(points, centers, self.lwh, self.yaw).sum(axis=0) if len(centers) else np.zeros(0)
                )
                self.key_counts[key] = (counts, free)
                self._render_cameras(j, key, ts, ego, ego_pos, centers)
        # A sweep belongs to the next keyframe's sample (nuScenes' sample_token of sweeps).
        owner = min(self.cfg.samples_per_scene - 1, max(0, -(-j // KEYFRAME_EVERY)))
        return {
            "token": self.tok("sd", self.name, "LIDAR_TOP", j),
            "sample_token": self.tok("sample", self.name, owner),
            "ego_pose_token": ego_tok,
            "calibrated_sensor_token": self.lidar_cs,
            "timestamp": ts,
            "fileformat": "pcd",
            "is_key_frame": is_key,
            "height": 0,
            "width": 0,
            "filename": filename,
        }

    def _render_cameras(
        self, j: int, key: int, ts: int, ego: np.ndarray, ego_pos: np.ndarray, centers: np.ndarray
    ) -> None:
        looks = [o.look for o in self.scene.instances]
        marks = None if self.cfg.tables_only else _lane_marks(self.scene, ego_pos)
        for cam, (cs_tok, pose, K) in self.cameras.items():
            cam_file = f"samples/{cam}/{self.name}__{cam}__{ts}.jpg"
            if not self.cfg.tables_only:
                image = render(
                    centers, self.lwh, self.yaw, looks, ego @ pose, K, self.width, self.height, lane_marks=marks
                )
                write_jpeg(self.out / cam_file, image)
            cam_ego = self.tok("ego", self.name, cam, j)
            self.rows["ego_pose"].append(_pose_row(cam_ego, ts, ego))
            self.rows["sample_data"].append(
                {
                    "token": self.tok("sd", self.name, cam, j),
                    "sample_token": self.tok("sample", self.name, key),
                    "ego_pose_token": cam_ego,
                    "calibrated_sensor_token": cs_tok,
                    "timestamp": ts,
                    "fileformat": "jpg",
                    "is_key_frame": True,
                    "height": self.height,
                    "width": self.width,
                    "filename": cam_file,
                }
            )

    def annotation(self, i: int, k: int, sample_token: str) -> dict[str, Any] | None:
        """Instance ``i`` at keyframe ``k``, or None when it is beyond the annotation range."""
        inst = self.scene.instances[i]
        t = k * 0.5
        ego_pos, _ = self.scene.ego(t)
        center = self.scene.to_global(inst.position(t))
        if np.hypot(*(center[:2] - ego_pos[:2])) > ANNOTATION_RANGE_M:
            return None
        counts, free = self.key_counts[k]
        n_lidar = int(counts[i])
        ratio = n_lidar / free[i] if free[i] > 0 else 0.0
        vis = "4" if ratio > 0.8 else "3" if ratio > 0.6 else "2" if ratio > 0.4 else "1"
        is_vehicle = (inst.category or "").startswith("vehicle")
        n_radar = (
            int(self.rng.poisson(min(6.0, 1.0 + n_lidar / 20)))
            if is_vehicle and (inst.speed > 0.2 or n_lidar > 0)
            else 0
        )
        q = matrix_to_quat(ego_matrix(np.zeros(3), self.yaw[i])[None, :3, :3])[0]
        return {
            "token": self.tok("ann", self.name, i, k),
            "sample_token": sample_token,
            "instance_token": self.tok("instance", self.name, i),
            "visibility_token": vis,
            "attribute_tokens": [self.tok("attribute", inst.attribute)] if inst.attribute else [],
            "translation": center.tolist(),
            "size": [float(inst.lwh[1]), float(inst.lwh[0]), float(inst.lwh[2])],
            "rotation": q.tolist(),
            "num_lidar_pts": n_lidar,
            "num_radar_pts": n_radar,
        }

    def run(self) -> dict[str, list[Any]]:
        # Tables only: keyframes alone, no sensor files written.
        sweeps = 1 if self.cfg.tables_only else self.cfg.sweeps
        lidar_sd = [self.write_sweep(j) for j in sweep_indices(self.cfg.samples_per_scene, sweeps)]
        _link(lidar_sd)
        for cam in self.cameras:
            _link([r for r in self.rows["sample_data"] if f"__{cam}__" in r["filename"]])
        self.rows["sample_data"].extend(lidar_sd)
        scene_tok, log_tok = self.tok("scene", self.name), self.tok("log", self.name)
        samples = [
            {
                "token": self.tok("sample", self.name, k),
                "timestamp": self.t0_us + int(round(k * 0.5 * 1e6)),
                "scene_token": scene_tok,
            }
            for k in range(self.cfg.samples_per_scene)
        ]
        _link(samples)
        self.rows["sample"] = samples
        per_instance: dict[int, list[dict[str, Any]]] = {}
        annotated = [i for i, o in enumerate(self.scene.instances) if o.category is not None]
        for k, sample in enumerate(samples):
            for i in annotated:
                ann = self.annotation(i, k, str(sample["token"]))
                if ann is not None:
                    per_instance.setdefault(i, []).append(ann)
        for i, anns in per_instance.items():
            _link(anns)
            self.rows["sample_annotation"].extend(anns)
            self.rows["instance"].append(
                {
                    "token": self.tok("instance", self.name, i),
                    "category_token": self.tok("category", self.scene.instances[i].category),
                    "nbr_annotations": len(anns),
                    "first_annotation_token": anns[0]["token"],
                    "last_annotation_token": anns[-1]["token"],
                }
            )
        self.rows["scene"].append(
            {
                "token": scene_tok,
                "log_token": log_tok,
                "nbr_samples": len(samples),
                "first_sample_token": samples[0]["token"],
                "last_sample_token": samples[-1]["token"],
                "name": self.name,
                "description": f"synthetic long-tailed scene {self.index}",
            }
        )
        self.rows["log"].append(
            {
                "token": log_tok,
                "logfile": f"synth-{self.name}",
                "vehicle": "synth",
                "date_captured": "2026-12-13",
                "location": "synth-city",
            }
        )
        return self.rows


def simulate_scene(args: tuple[SynthConfig, int, str, str]) -> dict[str, list[Any]]:
    """Generate one scene's sensor files and table rows (a pool worker's job)."""
    cfg, index, name, out_dir = args
    return _SceneWriter(cfg, index, name, Path(out_dir)).run()


def _lane_marks(scene: Scene, ego_pos: np.ndarray) -> np.ndarray:
    """Dashed centre lines and solid road edges near the ego, as global 3D segments."""
    local_x = (ego_pos[0] - scene.origin[0]) * np.cos(scene.theta) + (ego_pos[1] - scene.origin[1]) * np.sin(
        scene.theta
    )
    xs = np.arange(np.floor(local_x / 6) * 6 - 60, local_x + 60, 6.0)
    segs = []
    for y, dash in ((0.0, 3.0), (-3.5, 3.0), (3.5, 3.0), (-7.5, 6.0), (7.5, 6.0)):
        for x in xs:
            segs.append([[x, y, 0.01], [x + dash, y, 0.01]])
    return scene.to_global(np.asarray(segs))


def _link(records: list[dict[str, Any]]) -> None:
    """Set prev/next tokens along a time-ordered list."""
    for a, b in zip(records[:-1], records[1:]):
        a["next"], b["prev"] = b["token"], a["token"]
    if records:
        records[0].setdefault("prev", "")
        records[-1].setdefault("next", "")
    for r in records:
        r.setdefault("prev", "")
        r.setdefault("next", "")


def _static_tables(seed: int, log_tokens: list[str]) -> dict[str, list[Any]]:
    sensors = [{"token": token(seed, "sensor", "LIDAR_TOP"), "channel": "LIDAR_TOP", "modality": "lidar"}]
    sensors += [{"token": token(seed, "sensor", c[0]), "channel": c[0], "modality": "camera"} for c in CAMERAS]
    return {
        "category": [
            {"token": token(seed, "category", c), "name": c, "description": f"nuScenes category {c}"}
            for c in NUSCENES_CATEGORIES
        ],
        "attribute": [{"token": token(seed, "attribute", a), "name": a, "description": a} for a in ATTRIBUTES],
        "visibility": [{"token": t, "level": level, "description": d} for t, level, d in VISIBILITY_LEVELS],
        "sensor": sensors,
        "map": [
            {
                "token": token(seed, "map", "synth"),
                "category": "semantic_prior",
                "filename": "maps/synth.png",
                "log_tokens": log_tokens,
            }
        ],
    }


def generate(
    out_dir: str | Path, cfg: SynthConfig, progress: Callable[[int, int], None] | None = None
) -> dict[str, Any]:
    """Write the dataset under ``out_dir``; returns a summary (version, scenes, samples, split sizes)."""
    out = Path(out_dir)
    split = scene_names(cfg)
    split_of = {n: s for s, members in split.items() for n in members}
    names = sorted(split_of)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(cfg.for_split(split_of[name]), i, name, str(out)) for i, name in enumerate(names)]
    results = []
    if cfg.workers > 1 and len(jobs) > 1:
        with fork_pool(cfg.workers) as pool:
            for res in pool.imap(simulate_scene, jobs):
                results.append(res)
                if progress:
                    progress(len(results), len(jobs))
    else:
        for job in jobs:
            results.append(simulate_scene(job))
            if progress:
                progress(len(results), len(jobs))
    tables: dict[str, list[Any]] = {}
    for res in results:
        for key, values in res.items():
            tables.setdefault(key, []).extend(values)
    tables.update(_static_tables(cfg.seed, [r["token"] for r in tables["log"]]))
    table_dir = out / cfg.version
    table_dir.mkdir(parents=True, exist_ok=True)
    for key, values in tables.items():
        (table_dir / f"{key}.json").write_text(json.dumps(values))
    (out / "maps").mkdir(exist_ok=True)
    cv2.imwrite(str(out / "maps" / "synth.png"), np.full((64, 64), 255, np.uint8))
    split = {k: sorted(v) for k, v in split.items()}
    (out / "splits.json").write_text(json.dumps(split, indent=1))
    return {
        "dataroot": str(out),
        "version": cfg.version,
        "scenes": len(names),
        "samples": len(tables["sample"]),
        "annotations": len(tables["sample_annotation"]),
        "train_scenes": len(split["train"]),
        "val_scenes": len(split["val"]),
        "test_scenes": len(split["test"]),
    }

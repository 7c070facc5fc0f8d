"""Writing the synthetic world as a nuScenes-format dataset (tables + sensor files)."""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
from pathlib import Path

import cv2
import numpy as np

from lt3d.data.nuscenes import official_splits
from lt3d.data.synth.camera import render, write_jpeg
from lt3d.data.synth.config import ATTRIBUTES, NUSCENES_CATEGORIES, VISIBILITY_LEVELS, SynthConfig
from lt3d.data.synth.lidar import beam_directions, cast
from lt3d.data.synth.rig import CAMERAS, IMAGE_WH, LIDAR_TO_EGO_R, LIDAR_TO_EGO_T, cam_to_ego
from lt3d.data.synth.world import ANNOTATION_RANGE_M, Scene, make_scene
from lt3d.errors import LT3DError
from lt3d.geometry import matrix_to_quat, points_in_boxes

SWEEP_DT_S = 0.05  # 20 Hz LiDAR
KEYFRAME_EVERY = 10  # 2 Hz keyframes
BASE_TIMESTAMP_US = 1_533_000_000_000_000
FLOAT_TOL = 1e-12


def token(seed: int, *parts) -> str:
    return hashlib.md5("|".join(map(str, (seed, *parts))).encode()).hexdigest()


def ego_matrix(position: np.ndarray, yaw: float) -> np.ndarray:
    pose = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = position
    return pose


def scene_names(cfg: SynthConfig) -> tuple[list[str], set[str]]:
    """Scene names from the official lists (so the devkit's splits apply) and the val names."""
    splits = official_splits()
    if cfg.scenes <= 10:
        n_val = min(len(splits["mini_val"]), max(1, round(cfg.scenes * cfg.val_fraction))) if cfg.scenes > 1 else 0
        n_train = cfg.scenes - n_val
        if n_train > len(splits["mini_train"]):
            n_train, n_val = len(splits["mini_train"]), cfg.scenes - len(splits["mini_train"])
        train, val = splits["mini_train"][:n_train], splits["mini_val"][:n_val]
    else:
        n_val = min(len(splits["val"]), max(1, round(cfg.scenes * cfg.val_fraction)))
        n_train = cfg.scenes - n_val
        if n_train > len(splits["train"]):
            raise LT3DError(f"at most {len(splits['train']) + len(splits['val'])} scenes (official scene names)")
        train, val = splits["train"][:n_train], splits["val"][:n_val]
    return sorted(train + val), set(val)


def simulate_scene(args: tuple[SynthConfig, int, str, str]) -> dict[str, list]:
    """Generate one scene's sensor files and table rows."""
    cfg, index, name, out_dir = args
    out = Path(out_dir)
    seed = cfg.seed
    scene = make_scene(cfg, index, name)
    rng = np.random.default_rng([seed, index, 1])
    dirs = beam_directions(cfg.beams, cfg.azimuth_steps)
    rows: dict[str, list] = {k: [] for k in ("scene", "log", "sample", "sample_data", "ego_pose", "calibrated_sensor",
                                             "sample_annotation", "instance")}
    scene_tok = token(seed, "scene", name)
    log_tok = token(seed, "log", name)
    rows["log"].append({"token": log_tok, "logfile": f"synth-{name}", "vehicle": "synth", "date_captured": "2026-12-13",
                        "location": "synth-city"})
    lidar_cs = token(seed, "cs", name, "LIDAR_TOP")
    rows["calibrated_sensor"].append({"token": lidar_cs, "sensor_token": token(seed, "sensor", "LIDAR_TOP"),
                                      "translation": LIDAR_TO_EGO_T.tolist(),
                                      "rotation": matrix_to_quat(LIDAR_TO_EGO_R[None])[0].tolist(),
                                      "camera_intrinsic": []})
    scale = cfg.image_scale
    width, height = int(round(IMAGE_WH[0] * scale)), int(round(IMAGE_WH[1] * scale))
    cam_cs = {}
    for cam, yaw_deg, focal, pos in CAMERAS:
        pose = cam_to_ego(yaw_deg, pos)
        K = np.array([[focal * scale, 0, width / 2], [0, focal * scale, height / 2], [0, 0, 1]])
        cam_cs[cam] = (token(seed, "cs", name, cam), pose, K)
        rows["calibrated_sensor"].append({"token": cam_cs[cam][0], "sensor_token": token(seed, "sensor", cam),
                                          "translation": pose[:3, 3].tolist(),
                                          "rotation": matrix_to_quat(pose[None, :3, :3])[0].tolist(),
                                          "camera_intrinsic": K.tolist()})
    lidar_pose = np.eye(4)
    lidar_pose[:3, :3], lidar_pose[:3, 3] = LIDAR_TO_EGO_R, LIDAR_TO_EGO_T
    inst = scene.instances
    annotated = [i for i, o in enumerate(inst) if o.category is not None]
    lwh = np.array([o.lwh for o in inst]).reshape(-1, 3)
    yaw_global = np.array([o.yaw + scene.theta for o in inst])
    looks = [o.look for o in inst]
    t0_us = BASE_TIMESTAMP_US + index * 100_000_000
    n_sweeps_total = (cfg.samples_per_scene - 1) * KEYFRAME_EVERY + 1
    sweep_ids = [j for j in range(-(cfg.sweeps - 1), n_sweeps_total)
                 if j >= 0 and j % KEYFRAME_EVERY == 0 or (KEYFRAME_EVERY - j % KEYFRAME_EVERY) % KEYFRAME_EVERY < cfg.sweeps]
    lidar_sd: list[dict] = []
    key_hits: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for j in sweep_ids:
        t = j * SWEEP_DT_S
        ts = t0_us + int(round(t * 1e6))
        ego_pos, ego_yaw = scene.ego(t)
        ego = ego_matrix(ego_pos, ego_yaw)
        sensor = ego @ lidar_pose
        centers = scene.to_global(np.array([o.position(t) for o in inst]).reshape(-1, 3))
        points, hit_box, ray, free = cast(sensor[:3, 3], ego_yaw, dirs, centers, lwh, yaw_global, rng,
                                          cfg.range_noise_m, cfg.dropout)
        local = (points - sensor[:3, 3]) @ sensor[:3, :3]
        intensity = np.where(hit_box >= 0, np.array([o.reflectivity for o in inst] + [0.0])[hit_box],
                             rng.uniform(2, 12, len(hit_box))) + rng.normal(0, 3, len(hit_box))
        ring = ray // cfg.azimuth_steps
        cloud = np.column_stack([local, np.clip(intensity, 0, 255), ring]).astype(np.float32)
        is_key = j >= 0 and j % KEYFRAME_EVERY == 0
        folder = "samples" if is_key else "sweeps"
        filename = f"{folder}/LIDAR_TOP/{name}__LIDAR_TOP__{ts}.pcd.bin"
        (out / filename).parent.mkdir(parents=True, exist_ok=True)
        cloud.tofile(out / filename)
        ego_tok = token(seed, "ego", name, "LIDAR_TOP", j)
        rows["ego_pose"].append({"token": ego_tok, "timestamp": ts, "translation": ego[:3, 3].tolist(),
                                 "rotation": matrix_to_quat(ego[None, :3, :3])[0].tolist()})
        key_index = j // KEYFRAME_EVERY if is_key else None
        # A sweep belongs to the next keyframe's sample (as in nuScenes, sample_token of sweeps).
        owner = min(cfg.samples_per_scene - 1, max(0, -(-j // KEYFRAME_EVERY)))
        lidar_sd.append({"token": token(seed, "sd", name, "LIDAR_TOP", j), "sample_token": token(seed, "sample", name, owner),
                         "ego_pose_token": ego_tok, "calibrated_sensor_token": lidar_cs, "timestamp": ts,
                         "fileformat": "pcd", "is_key_frame": is_key, "height": 0, "width": 0, "filename": filename})
        if is_key:
            # num_lidar_pts as an annotator counts it: returned points inside the annotated box.
            counts = points_in_boxes(points, centers, lwh, yaw_global).sum(axis=0) if len(inst) else np.zeros(0, int)
            key_hits[key_index] = (counts, free)
            for cam, (cs_tok, pose, K) in cam_cs.items():
                cam2global = ego @ pose
                image = render(centers, lwh, yaw_global, looks, cam2global, K, width, height,
                               lane_marks=_lane_marks(scene, ego_pos))
                cam_file = f"samples/{cam}/{name}__{cam}__{ts}.jpg"
                write_jpeg(out / cam_file, image)
                cam_ego = token(seed, "ego", name, cam, j)
                rows["ego_pose"].append({"token": cam_ego, "timestamp": ts, "translation": ego[:3, 3].tolist(),
                                         "rotation": matrix_to_quat(ego[None, :3, :3])[0].tolist()})
                rows["sample_data"].append({"token": token(seed, "sd", name, cam, j),
                                            "sample_token": token(seed, "sample", name, key_index),
                                            "ego_pose_token": cam_ego, "calibrated_sensor_token": cs_tok,
                                            "timestamp": ts, "fileformat": "jpg", "is_key_frame": True,
                                            "height": height, "width": width, "filename": cam_file})
    _link(lidar_sd)
    for cam in cam_cs:
        _link([r for r in rows["sample_data"] if f"__{cam}__" in r["filename"]])
    rows["sample_data"].extend(lidar_sd)
    # Samples, annotations and instances.
    samples = []
    for k in range(cfg.samples_per_scene):
        samples.append({"token": token(seed, "sample", name, k), "timestamp": t0_us + int(round(k * 0.5 * 1e6)),
                        "scene_token": scene_tok})
    _link(samples)
    rows["sample"] = samples
    per_instance: dict[int, list[dict]] = {}
    for k in range(cfg.samples_per_scene):
        t = k * 0.5
        ego_pos, _ = scene.ego(t)
        counts, free = key_hits[k]
        for i in annotated:
            center = scene.to_global(inst[i].position(t))
            if np.hypot(*(center[:2] - ego_pos[:2])) > ANNOTATION_RANGE_M:
                continue
            n_lidar = int(counts[i])
            ratio = n_lidar / free[i] if free[i] > 0 else 0.0
            vis = "4" if ratio > 0.8 else "3" if ratio > 0.6 else "2" if ratio > 0.4 else "1"
            moving_vehicle = inst[i].speed > 0.2 and inst[i].category.startswith("vehicle")
            n_radar = int(rng.poisson(min(6.0, 1.0 + n_lidar / 20))) if inst[i].category.startswith("vehicle") and (
                moving_vehicle or n_lidar > 0) else 0
            q = matrix_to_quat(ego_matrix(np.zeros(3), yaw_global[i])[None, :3, :3])[0]
            ann = {"token": token(seed, "ann", name, i, k), "sample_token": samples[k]["token"],
                   "instance_token": token(seed, "instance", name, i), "visibility_token": vis,
                   "attribute_tokens": [token(seed, "attribute", inst[i].attribute)] if inst[i].attribute else [],
                   "translation": center.tolist(), "size": [float(inst[i].lwh[1]), float(inst[i].lwh[0]),
                                                            float(inst[i].lwh[2])],
                   "rotation": q.tolist(), "num_lidar_pts": n_lidar, "num_radar_pts": n_radar}
            per_instance.setdefault(i, []).append(ann)
    for i, anns in per_instance.items():
        _link(anns)
        rows["sample_annotation"].extend(anns)
        rows["instance"].append({"token": token(seed, "instance", name, i),
                                 "category_token": token(seed, "category", inst[i].category),
                                 "nbr_annotations": len(anns), "first_annotation_token": anns[0]["token"],
                                 "last_annotation_token": anns[-1]["token"]})
    rows["scene"].append({"token": scene_tok, "log_token": log_tok, "nbr_samples": len(samples),
                          "first_sample_token": samples[0]["token"], "last_sample_token": samples[-1]["token"],
                          "name": name, "description": f"synthetic long-tailed scene {index}"})
    return rows


def _lane_marks(scene: Scene, ego_pos: np.ndarray) -> np.ndarray:
    """Dashed centre lines and solid road edges near the ego, as global 3D segments."""
    local_x = (ego_pos[0] - scene.origin[0]) * np.cos(scene.theta) + (ego_pos[1] - scene.origin[1]) * np.sin(scene.theta)
    xs = np.arange(np.floor(local_x / 6) * 6 - 60, local_x + 60, 6.0)
    segs = []
    for y, dash in ((0.0, 3.0), (-3.5, 3.0), (3.5, 3.0), (-7.5, 6.0), (7.5, 6.0)):
        for x in xs:
            segs.append([[x, y, 0.01], [x + dash, y, 0.01]])
    return scene.to_global(np.asarray(segs))


def _link(records: list[dict]) -> None:
    """Set prev/next tokens along a time-ordered list."""
    for a, b in zip(records[:-1], records[1:]):
        a["next"], b["prev"] = b["token"], a["token"]
    if records:
        records[0].setdefault("prev", "")
        records[-1].setdefault("next", "")
    for r in records:
        r.setdefault("prev", "")
        r.setdefault("next", "")


def _static_tables(seed: int, log_tokens: list[str]) -> dict[str, list]:
    sensors = [{"token": token(seed, "sensor", "LIDAR_TOP"), "channel": "LIDAR_TOP", "modality": "lidar"}]
    sensors += [{"token": token(seed, "sensor", c[0]), "channel": c[0], "modality": "camera"} for c in CAMERAS]
    return {
        "category": [{"token": token(seed, "category", c), "name": c, "description": f"nuScenes category {c}"}
                     for c in NUSCENES_CATEGORIES],
        "attribute": [{"token": token(seed, "attribute", a), "name": a, "description": a} for a in ATTRIBUTES],
        "visibility": [{"token": t, "level": level, "description": d} for t, level, d in VISIBILITY_LEVELS],
        "sensor": sensors,
        "map": [{"token": token(seed, "map", "synth"), "category": "semantic_prior", "filename": "maps/synth.png",
                 "log_tokens": log_tokens}],
    }


def generate(out_dir: str | Path, cfg: SynthConfig, progress=None) -> dict:
    """Write the dataset under ``out_dir``; returns a summary (version, scenes, samples, split sizes)."""
    out = Path(out_dir)
    names, val = scene_names(cfg)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(cfg, i, name, str(out)) for i, name in enumerate(names)]
    results = []
    if cfg.workers > 1 and len(jobs) > 1:
        with mp.get_context("fork").Pool(cfg.workers) as pool:
            for res in pool.imap(simulate_scene, jobs):
                results.append(res)
                if progress:
                    progress(len(results), len(jobs))
    else:
        for job in jobs:
            results.append(simulate_scene(job))
            if progress:
                progress(len(results), len(jobs))
    tables: dict[str, list] = {}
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
    split = {"train": [n for n in names if n not in val], "val": [n for n in names if n in val]}
    (out / "splits.json").write_text(json.dumps(split, indent=1))
    return {"dataroot": str(out), "version": cfg.version, "scenes": len(names), "samples": len(tables["sample"]),
            "annotations": len(tables["sample_annotation"]), "train_scenes": len(split["train"]),
            "val_scenes": len(split["val"])}

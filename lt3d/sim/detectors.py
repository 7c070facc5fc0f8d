"""Simulated detectors on a table-level world: what the LT3D paper observes, in numbers we choose.

* LiDAR: localises well (decimetre noise) but confuses rare classes with their common siblings
  (child -> adult, stroller -> adult, emergency_vehicle -> car, ...), plus many low-score FPs.
* RGB (monocular 3D): recognises classes well but localises badly: the error grows with depth
  along the viewing ray. Each detection carries the ``camera`` that saw it.
* 2D: image boxes of the visible GT with pixel jitter and a few FPs, per camera.

These are stand-ins for real detectors so that the fusion stages, the evaluator and the demo can
run anywhere; they are not a benchmark of any real model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lt3d.cameras.projection import BOX_EDGES, DEFAULT_NEAR_M, project_in_cameras_kernel
from lt3d.cameras.rig import CameraRig, box_arrays
from lt3d.data.synth.rig import CAMERAS, IMAGE_WH, cam_to_ego
from lt3d.geometry import wrap_angle
from lt3d.sim.cases import _boxes_table, class_attributes, class_sizes, make_case, top_k_per_sample
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import Table, column_codes, table_from_columns
from lt3d.taxonomy import Taxonomy, load_taxonomy


@dataclass(frozen=True)
class World:
    gt: Table
    frames: Table
    cameras: Table
    bike_racks: Table | None


def make_cameras(frames: Table) -> Table:
    """Six nuScenes-like cameras per sample, posed from each sample's ego pose."""
    from lt3d.data.frames import cameras_table, pose_matrix

    ego = pose_matrix(
        np.stack([frames.col(c) for c in ("ego_x", "ego_y", "ego_z")], 1),
        np.stack([frames.col(c) for c in ("ego_qw", "ego_qx", "ego_qy", "ego_qz")], 1),
    )
    tokens, names, poses, intr = [], [], [], []
    for name, yaw_deg, focal, position in CAMERAS:
        poses.append(ego @ cam_to_ego(yaw_deg, position))
        tokens.append(frames.col("sample_token"))
        names.append(np.full(len(frames), name, dtype=object))
        intr.append(
            np.tile(
                np.array([[focal, 0, IMAGE_WH[0] / 2], [0, focal, IMAGE_WH[1] / 2], [0, 0, 1]]), (len(frames), 1, 1)
            )
        )
    order = np.argsort(np.concatenate(tokens).astype(str), kind="stable")
    return cameras_table(
        list(np.concatenate(tokens)[order]),
        list(np.concatenate(names)[order]),
        np.tile(IMAGE_WH, (len(order), 1)),
        np.concatenate(intr)[order],
        np.concatenate(poses)[order],
        None,
        {"tool": "sim.cameras"},
    )


def simulate_world(
    n_samples: int = 300, gt_per_sample: float = 30.0, seed: int = 0, taxonomy: str = "nuscenes-lt3d"
) -> World:
    """Long-tailed GT, ego poses and a six-camera rig (table level, no sensor data)."""
    case = make_case(
        n_samples=n_samples,
        gt_per_sample=gt_per_sample,
        preds_per_sample=1,
        taxonomy=taxonomy,
        seed=seed,
        empty_classes=0,
        max_range_m=55.0,
    )
    return World(gt=case.gt, frames=case.frames, cameras=make_cameras(case.frames), bike_racks=case.bike_racks)


def _confusion_targets(tax: Taxonomy) -> dict[int, int]:
    """Rare class -> the most frequent sibling (what a LiDAR detector tends to call it)."""
    from lt3d.sim.cases import long_tail_probs

    probs = long_tail_probs(tax)
    out = {}
    for i, c in enumerate(tax.classes):
        siblings = [tax.index(s) for s in tax.members(tax.parent[c]) if s != c]
        if siblings:
            top = max(siblings, key=lambda j: probs[j])
            if probs[top] > probs[i]:
                out[i] = top
    return out


def _background(
    world: World, n_per_sample: int, rng: np.random.Generator, tax: Taxonomy
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n_samples = len(world.frames)
    sample = np.repeat(np.arange(n_samples), n_per_sample)
    r = 55 * np.sqrt(rng.random(len(sample)))
    a = rng.uniform(-np.pi, np.pi, len(sample))
    ego = np.stack([world.frames.col("ego_x"), world.frames.col("ego_y")], 1)
    xyz = np.stack(
        [ego[sample, 0] + r * np.cos(a), ego[sample, 1] + r * np.sin(a), rng.normal(0.9, 0.3, len(sample))], 1
    )
    label = rng.integers(0, len(tax.classes), len(sample))
    return sample, xyz, label


def _sample_index(world: World, table: Table) -> np.ndarray:
    return column_codes(table, "sample_token", list(world.frames.col("sample_token").astype(str)))


def simulate_lidar(
    world: World,
    seed: int = 1,
    max_per_sample: int = 500,
    rare_confusion: float = 0.45,
    sibling_hypotheses: float = 0.6,
) -> Table:
    """LiDAR-like detections: precise boxes, rare classes often called by a common sibling, and
    extra lower-scored hypotheses of sibling classes on the same object (a per-class heatmap head
    fires for every class that looks alike in a point cloud: an adult is also a child/police
    officer candidate).
    """
    tax = load_taxonomy(world.gt.label_taxonomy)
    rng = np.random.default_rng(seed)
    gt = world.gt
    gt_label = tax.label_codes(gt.col("label"))
    gt_sample = _sample_index(world, gt)
    pts = gt.col("num_lidar_pts") if gt.has("num_lidar_pts") else np.ones(len(gt))
    seen = (rng.random(len(gt)) < 0.92) & (pts > 0)
    src = np.flatnonzero(seen)
    label = gt_label[src].copy()
    for rare, common in _confusion_targets(tax).items():
        idx = np.flatnonzero(label == rare)
        label[idx[rng.random(len(idx)) < rare_confusion]] = common
    score = rng.beta(6, 2, len(src))
    lca = tax.lca_matrix
    extra = src[rng.random(len(src)) < sibling_hypotheses]
    sib_label = np.array(
        [rng.choice(np.flatnonzero(lca[c] == 1)) if (lca[c] == 1).any() else c for c in gt_label[extra]], dtype=np.int64
    )
    src = np.r_[src, extra]
    label = np.r_[label, sib_label]
    score = np.r_[score, rng.beta(6, 2, len(extra)) * rng.uniform(0.3, 0.9, len(extra))]
    xyz = np.stack([gt.col(c) for c in ("x", "y", "z")], 1)[src] + rng.normal(0, 0.15, (len(src), 3))
    bg_sample, bg_xyz, bg_label = _background(world, max_per_sample, rng, tax)
    bg_score = rng.beta(1.2, 8, len(bg_sample))
    return _assemble(
        world,
        tax,
        rng,
        np.r_[gt_sample[src], bg_sample],
        np.r_[xyz, bg_xyz],
        np.r_[label, bg_label],
        np.r_[score, bg_score],
        np.r_[gt.col("yaw")[src], rng.uniform(-np.pi, np.pi, len(bg_sample))],
        max_per_sample,
        "sim.lidar",
        yaw_noise=0.1,
    )


def simulate_rgb(world: World, seed: int = 2, max_per_sample: int = 300, depth_error: float = 0.08) -> Table:
    """Monocular-3D-like detections: right classes, depth error ~ ``depth_error`` x distance.

    Each detection is tagged with the camera that sees its GT centre (``camera`` column).
    """
    tax = load_taxonomy(world.gt.label_taxonomy)
    rng = np.random.default_rng(seed)
    gt = world.gt
    rig = CameraRig.from_table(world.cameras)
    gt_sample = _sample_index(world, gt)
    cam_of_gt = _camera_seeing_centre(gt, gt_sample, world, rig)
    seen = (cam_of_gt >= 0) & (rng.random(len(gt)) < 0.85)
    src = np.flatnonzero(seen)
    label = tax.label_codes(gt.col("label"))[src].copy()
    wrong = rng.random(len(src)) < 0.08
    label[wrong] = rng.integers(0, len(tax.classes), int(wrong.sum()))
    centre = np.stack([gt.col(c) for c in ("x", "y", "z")], 1)[src]
    cam_pos = rig.trans[cam_of_gt[src]]
    ray = centre - cam_pos
    xyz = cam_pos + ray * (1 + rng.normal(0, depth_error, (len(src), 1))) + rng.normal(0, 0.2, (len(src), 3))
    score = rng.beta(5, 2, len(src))
    bg_sample, bg_xyz, bg_label = _background(world, max_per_sample, rng, tax)
    table = _assemble(
        world,
        tax,
        rng,
        np.r_[gt_sample[src], bg_sample],
        np.r_[xyz, bg_xyz],
        np.r_[label, bg_label],
        np.r_[score, rng.beta(1.2, 6, len(bg_sample))],
        np.r_[gt.col("yaw")[src], rng.uniform(-np.pi, np.pi, len(bg_sample))],
        max_per_sample,
        "sim.rgb",
        yaw_noise=0.3,
    )
    sample = _sample_index(world, table)
    cams = _camera_seeing_centre(table, sample, world, rig)
    names = np.asarray(rig.cameras, dtype=object)
    result: Table = table.filter(cams >= 0).with_column("camera", names[cams[cams >= 0]].tolist())
    return result


def _assemble(
    world: World,
    tax: Taxonomy,
    rng: np.random.Generator,
    sample: np.ndarray,
    xyz: np.ndarray,
    label: np.ndarray,
    score: np.ndarray,
    yaw: np.ndarray,
    cap: int,
    tool: str,
    yaw_noise: float,
) -> Table:
    keep = top_k_per_sample(sample, score, cap)
    sample, xyz, label, score, yaw = sample[keep], xyz[keep], label[keep], score[keep], yaw[keep]
    n = len(sample)
    lwh = class_sizes(tax)[label] * rng.uniform(0.9, 1.1, (n, 3))
    tokens = np.asarray(world.frames.col("sample_token"), dtype=object)
    cols = {
        "sample_token": tokens[sample],
        "label": np.asarray(tax.classes, dtype=object)[label],
        "score": score,
        "x": xyz[:, 0],
        "y": xyz[:, 1],
        "z": xyz[:, 2],
        "length": lwh[:, 0],
        "width": lwh[:, 1],
        "height": lwh[:, 2],
        "yaw": wrap_angle(yaw + rng.normal(0, yaw_noise, n)),
        "vx": rng.normal(0, 1, n),
        "vy": rng.normal(0, 1, n),
        "attribute": class_attributes(tax, label, rng),
    }
    return _boxes_table(cols, tax, Frame.GLOBAL, tuple(tokens), tool)


def _camera_seeing_centre(table: Table, sample: np.ndarray, world: World, rig: CameraRig) -> np.ndarray:
    """(N,) camera row whose image contains the box centre (first of the sample's cameras), or -1."""
    centre = np.stack([table.col(c).astype(np.float64) for c in ("x", "y", "z")], 1)
    tokens = np.asarray(world.frames.col("sample_token")).astype(str)
    rig_sample = np.searchsorted(np.asarray(rig.samples), tokens[sample])
    out = np.full(len(table), -1, np.int64)
    n_cams = np.diff(rig.offsets)
    for j in range(int(n_cams.max()) if len(n_cams) else 0):
        k = rig.offsets[rig_sample] + j
        valid = (j < n_cams[rig_sample]) & (out < 0)
        k = np.where(valid, k, 0)
        cam = np.einsum("nij,ni->nj", rig.rot[k], centre - rig.trans[k])
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = rig.intr[k, 0] * cam[:, 0] / z + rig.intr[k, 2]
            v = rig.intr[k, 1] * cam[:, 1] / z + rig.intr[k, 3]
        inside = valid & (z > 1.0) & (u >= 0) & (u < rig.wh[k, 0]) & (v >= 0) & (v < rig.wh[k, 1])
        out[inside] = k[inside]
    return out


def simulate_2d(world: World, seed: int = 3, max_per_camera: int = 50, jitter: float = 0.05) -> Table:
    """2D detections: projected visible GT with relative pixel jitter, 5% wrong class, plus FPs."""
    tax = load_taxonomy(world.gt.label_taxonomy)
    rng = np.random.default_rng(seed)
    rig = CameraRig.from_table(world.cameras)
    gt = world.gt
    tokens = np.asarray(world.frames.col("sample_token")).astype(str)
    gt_sample = _sample_index(world, gt)
    rig_sample = np.searchsorted(np.asarray(rig.samples), tokens[gt_sample])
    center, lwh, quat = box_arrays(gt)
    labels = tax.label_codes(gt.col("label"))
    rows_k, rows_box, rows_label = [], [], []
    n_cams = np.diff(rig.offsets)
    for j in range(int(n_cams.max()) if len(n_cams) else 0):
        k = np.where(j < n_cams[rig_sample], rig.offsets[rig_sample] + j, -1)
        boxes, vis = project_in_cameras_kernel(
            center, lwh, quat, k, rig.rot, rig.trans, rig.intr, rig.wh, DEFAULT_NEAR_M, BOX_EDGES
        )
        vis &= rng.random(len(vis)) < 0.9
        rows_k.append(k[vis])
        rows_box.append(boxes[vis])
        rows_label.append(labels[vis])
    k = np.concatenate(rows_k)
    box = np.concatenate(rows_box)
    label = np.concatenate(rows_label)
    wrong = rng.random(len(label)) < 0.05
    label[wrong] = rng.integers(0, len(tax.classes), int(wrong.sum()))
    size = np.stack([box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]], 1)
    box = box + rng.normal(0, jitter, box.shape) * np.repeat(size, 2, axis=1)
    score = rng.beta(5, 2, len(k))
    n_fp = len(rig.keys) * max_per_camera  # then capped to max_per_camera by score
    fp_k = rng.integers(0, len(rig.keys), n_fp)
    fp_xy = rng.uniform(0, 1, (n_fp, 2)) * rig.wh[fp_k]
    fp_wh = rng.uniform(10, 200, (n_fp, 2))
    k = np.r_[k, fp_k]
    box = np.r_[box, np.concatenate([fp_xy, fp_xy + fp_wh], 1)]
    label = np.r_[label, rng.integers(0, len(tax.classes), n_fp)]
    score = np.r_[score, rng.beta(1.2, 6, n_fp)]
    box[:, [0, 2]] = np.clip(box[:, [0, 2]], 0, rig.wh[k, :1])
    box[:, [1, 3]] = np.clip(box[:, [1, 3]], 0, rig.wh[k, 1:])
    box[:, 2] = np.maximum(box[:, 2], box[:, 0])
    box[:, 3] = np.maximum(box[:, 3], box[:, 1])
    keep = top_k_per_sample(k, score, max_per_camera)
    keys = np.asarray(rig.keys)[k[keep]]
    parts = np.char.partition(keys.astype(str), "|")
    cols = {
        "sample_token": parts[:, 0].astype(object),
        "camera": parts[:, 2].astype(object),
        "label": np.asarray(tax.classes, dtype=object)[label[keep]],
        "score": score[keep],
        **{c: box[keep, i] for i, c in enumerate(("x1", "y1", "x2", "y2"))},
    }
    return table_from_columns(cols, TableKind.BOXES2D, taxonomy=tax.name, provenance=({"tool": "sim.2d"},))


@dataclass(frozen=True)
class Example:
    """A simulated world and its three detectors' tables: what the tutorials run on.

    ``gt``, ``frames``, ``cameras``, ``bike_racks``: as ``read_gt`` gives them; ``lidar`` and
    ``rgb``: Boxes3D predictions (global frame); ``boxes2d``: image detections.
    """

    gt: Table
    frames: Table
    cameras: Table
    bike_racks: Table | None
    lidar: Table
    rgb: Table
    boxes2d: Table

    def __repr__(self) -> str:
        return (
            f"Example({len(self.frames)} samples: gt {len(self.gt)}, lidar {len(self.lidar)}, rgb {len(self.rgb)}, "
            f"boxes2d {len(self.boxes2d)} rows)"
        )


def example_tables(n_samples: int = 20, seed: int = 0) -> Example:
    """Simulated GT and LiDAR / RGB / 2D detections of ``n_samples`` samples (tables only, no
    sensor data; a fraction of a second): ``lt3d.example_tables()``.
    """
    world = simulate_world(n_samples=n_samples, seed=seed)
    return Example(
        world.gt,
        world.frames,
        world.cameras,
        world.bike_racks,
        simulate_lidar(world),
        simulate_rgb(world),
        simulate_2d(world),
    )

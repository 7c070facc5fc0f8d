"""Random long-tailed evaluation cases at any scale, vectorised.

``make_case`` draws ground truth around per-sample ego poses with a Zipf-like class frequency, and
predictions with the errors a detector makes: misses, localisation noise, sibling confusions,
duplicates, background false positives, tied scores, NaN velocities. Deterministic by seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lt3d.geometry import wrap_angle
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import Table, table_from_columns
from lt3d.taxonomy import Taxonomy, load_taxonomy

# Typical (length, width, height) per coarse class, metres.
_COARSE_SIZE = {"vehicle": (4.5, 1.9, 1.7), "pedestrian": (0.7, 0.7, 1.7), "movable": (0.6, 0.5, 1.0)}
_SIZE_OVERRIDE = {"truck": (7.0, 2.5, 3.0), "bus": (11.0, 2.9, 3.5), "trailer": (10.0, 2.7, 3.8),
                  "construction_vehicle": (6.5, 2.8, 3.2), "bicycle": (1.8, 0.6, 1.3), "motorcycle": (2.1, 0.8, 1.5),
                  "child": (0.5, 0.5, 1.2), "stroller": (1.0, 0.6, 1.1), "barrier": (2.2, 0.5, 1.0),
                  "traffic_cone": (0.4, 0.4, 1.0), "debris": (0.8, 0.8, 0.4), "pushable_pullable": (0.8, 0.6, 1.0)}
ATTRIBUTES = {"vehicle": ("vehicle.moving", "vehicle.parked", "vehicle.stopped"),
              "pedestrian": ("pedestrian.moving", "pedestrian.standing", "pedestrian.sitting_lying_down"),
              "cycle": ("cycle.with_rider", "cycle.without_rider")}


@dataclass(frozen=True)
class Case:
    gt: Table
    pred: Table
    frames: Table
    bike_racks: Table


def class_sizes(tax: Taxonomy) -> np.ndarray:
    """(C,3) typical length, width, height per class."""
    out = []
    for c in tax.classes:
        coarse = tax.parent[c].lower()
        out.append(_SIZE_OVERRIDE.get(c, _COARSE_SIZE.get(coarse, (1.5, 1.0, 1.5))))
    return np.asarray(out, dtype=np.float64)


def class_attributes(tax: Taxonomy, label: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A plausible nuScenes attribute per box ('' for classes without attributes)."""
    out = np.full(len(label), "", dtype=object)
    for i, c in enumerate(tax.classes):
        options = ATTRIBUTES["cycle"] if c in ("bicycle", "motorcycle") else ATTRIBUTES.get(tax.parent[c], ())
        if c in ("traffic_cone", "barrier", "debris", "pushable_pullable", "stroller", "personal_mobility"):
            options = ()
        idx = np.flatnonzero(label == i)
        if options and len(idx):
            out[idx] = np.asarray(options, dtype=object)[rng.integers(0, len(options), len(idx))]
    return out


# Rough relative frequencies with nuScenes's imbalance (consistent with the Many > 50k, Medium 5k-50k,
# Few < 5k split of the LT3D paper); for generating worlds only, not a measured statistic.
NUSCENES_LIKE_FREQUENCY = {
    "car": 400, "adult": 160, "barrier": 120, "traffic_cone": 80, "truck": 70, "trailer": 20,
    "pushable_pullable": 24, "bus": 13, "construction_vehicle": 12, "motorcycle": 10, "bicycle": 9,
    "construction_worker": 9, "debris": 3, "emergency_vehicle": 2, "child": 1.6, "police_officer": 1.1,
    "stroller": 1.0, "personal_mobility": 0.7, "pedestrian": 170,
}


def long_tail_probs(tax: Taxonomy, exponent: float = 1.6) -> np.ndarray:
    """Class probabilities: nuScenes-like for nuScenes classes, Zipf-like in class order otherwise."""
    if all(c in NUSCENES_LIKE_FREQUENCY for c in tax.classes):
        p = np.array([NUSCENES_LIKE_FREQUENCY[c] for c in tax.classes], dtype=np.float64)
    else:
        p = 1.0 / np.arange(1, len(tax.classes) + 1) ** exponent
    return p / p.sum()


def _boxes_table(cols: dict, tax: Taxonomy, frame: Frame, samples: tuple[str, ...], tool: str) -> Table:
    return table_from_columns(cols, TableKind.BOXES3D, frame=frame, taxonomy=tax.name,
                              provenance=({"tool": tool},), samples=samples)


def make_frames(n_samples: int, rng: np.random.Generator, prefix: str = "sample") -> tuple[tuple[str, ...], Table, np.ndarray]:
    from lt3d.data.frames import frames_table

    tokens = tuple(f"{prefix}{i:06d}" for i in range(n_samples))
    ego_xy = rng.uniform(0, 2000, (n_samples, 2))
    ego_yaw = rng.uniform(-np.pi, np.pi, n_samples)
    poses = np.tile(np.eye(4), (n_samples, 1, 1))
    c, s = np.cos(ego_yaw), np.sin(ego_yaw)
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
    poses[:, :2, 3] = ego_xy
    scenes = [f"scene-{i // 40:04d}" for i in range(n_samples)]
    frames = frames_table(list(tokens), scenes, list(np.arange(n_samples) * 500_000), poses, {"tool": "sim"})
    return tokens, frames, np.concatenate([ego_xy, np.zeros((n_samples, 1))], axis=1)


def make_case(n_samples: int = 50, gt_per_sample: float = 30.0, preds_per_sample: int = 120, *,
              taxonomy: str = "nuscenes-lt3d", seed: int = 0, max_range_m: float = 60.0,
              empty_classes: int = 1, tie_fraction: float = 0.1, with_bike_racks: bool = True) -> Case:
    """A random evaluation case in the global frame.

    Args:
        n_samples: samples (keyframes).
        gt_per_sample: mean GT boxes per sample (Poisson).
        preds_per_sample: at most this many predictions per sample (the nuScenes cap is 500).
        taxonomy: class taxonomy.
        seed: RNG seed (deterministic).
        max_range_m: GT placed uniformly in a disc of this radius (beyond the 30-50 m class ranges).
        empty_classes: the rarest classes get no GT at all (predictions of them are all FPs).
        tie_fraction: fraction of prediction scores rounded to 2 decimals (equal scores).
        with_bike_racks: add bike racks around some bicycles/motorcycles.
    """
    tax = load_taxonomy(taxonomy)
    rng = np.random.default_rng(seed)
    n_cls = len(tax.classes)
    tokens, frames, ego = make_frames(n_samples, rng)
    probs = long_tail_probs(tax)
    if empty_classes:
        probs[np.argsort(probs)[:empty_classes]] = 0
        probs /= probs.sum()
    counts = rng.poisson(gt_per_sample, n_samples)
    gt_sample = np.repeat(np.arange(n_samples), counts)
    n_gt = len(gt_sample)
    gt_label = rng.choice(n_cls, n_gt, p=probs)
    radius = max_range_m * np.sqrt(rng.random(n_gt))
    angle = rng.uniform(-np.pi, np.pi, n_gt)
    gt_xyz = ego[gt_sample] + np.stack([radius * np.cos(angle), radius * np.sin(angle), rng.normal(0.9, 0.3, n_gt)], 1)
    gt_lwh = class_sizes(tax)[gt_label] * rng.uniform(0.85, 1.15, (n_gt, 3))
    gt_yaw = rng.uniform(-np.pi, np.pi, n_gt)
    gt_vel = rng.normal(0, 2, (n_gt, 2))
    gt_vel[rng.random(n_gt) < 0.05] = np.nan
    gt_attr = class_attributes(tax, gt_label, rng)
    num_lidar = rng.poisson(np.maximum(1.0, 200.0 / (1 + radius)), n_gt).astype(np.int32)
    num_lidar[rng.random(n_gt) < 0.05] = 0
    num_radar = (rng.random(n_gt) < 0.3).astype(np.int32) * rng.integers(0, 3, n_gt).astype(np.int32)

    # Predictions: detected GT (with noise and confusions), duplicates, background FPs.
    detected = rng.random(n_gt) < 0.8
    det_src = np.flatnonzero(detected)
    dup_src = det_src[rng.random(len(det_src)) < 0.15]
    src = np.concatenate([det_src, dup_src])
    n_fp = int(n_samples * max(1, preds_per_sample - 1.2 * gt_per_sample))
    fp_sample = rng.integers(0, n_samples, n_fp)
    sigma = np.where(rng.random(len(src)) < 0.7, 0.3, 1.5)
    p_xyz = gt_xyz[src] + rng.normal(0, 1, (len(src), 3)) * sigma[:, None] * [1, 1, 0.2]
    p_label = gt_label[src].copy()
    confuse = rng.random(len(src)) < 0.2
    if confuse.any():
        lca = tax.lca_matrix
        for i in np.flatnonzero(confuse):
            siblings = np.flatnonzero(lca[p_label[i]] == 1)
            if len(siblings):
                p_label[i] = rng.choice(siblings)
    fp_r = max_range_m * np.sqrt(rng.random(n_fp))
    fp_a = rng.uniform(-np.pi, np.pi, n_fp)
    fp_xyz = ego[fp_sample] + np.stack([fp_r * np.cos(fp_a), fp_r * np.sin(fp_a), rng.normal(0.9, 0.3, n_fp)], 1)
    fp_label = rng.integers(0, n_cls, n_fp)
    pred_sample = np.concatenate([gt_sample[src], fp_sample])
    pred_xyz = np.concatenate([p_xyz, fp_xyz])
    pred_label = np.concatenate([p_label, fp_label])
    n_pred = len(pred_sample)
    pred_lwh = class_sizes(tax)[pred_label] * rng.uniform(0.8, 1.2, (n_pred, 3))
    pred_yaw = np.concatenate([wrap_angle(gt_yaw[src] + rng.normal(0, 0.3, len(src))), rng.uniform(-np.pi, np.pi, n_fp)])
    pred_vel = np.concatenate([gt_vel[src] + rng.normal(0, 0.5, (len(src), 2)), rng.normal(0, 2, (n_fp, 2))])
    pred_vel[rng.random(n_pred) < 0.05] = np.nan
    score = np.concatenate([rng.beta(4, 2, len(src)), rng.beta(1.5, 4, n_fp)])
    ties = rng.random(n_pred) < tie_fraction
    score[ties] = np.round(score[ties], 2)
    pred_attr = class_attributes(tax, pred_label, rng)
    # Cap per sample by score and group rows by sample, shuffled inside a sample.
    perm = np.lexsort((rng.random(n_pred), pred_sample))
    keys = (pred_sample[perm], -score[perm])
    rank_order = np.lexsort((keys[1], keys[0]))
    rank = np.empty(n_pred, np.int64)
    starts = np.r_[0, np.cumsum(np.bincount(pred_sample, minlength=n_samples))[:-1]]
    rank[rank_order] = np.arange(n_pred) - starts[pred_sample[perm][rank_order]]
    perm = perm[rank < preds_per_sample]

    def tok(idx: np.ndarray) -> np.ndarray:
        return np.asarray(tokens, dtype=object)[idx]

    gt_cols = {"sample_token": tok(gt_sample), "label": np.asarray(tax.classes, dtype=object)[gt_label],
               "x": gt_xyz[:, 0], "y": gt_xyz[:, 1], "z": gt_xyz[:, 2], "length": gt_lwh[:, 0], "width": gt_lwh[:, 1],
               "height": gt_lwh[:, 2], "yaw": gt_yaw, "vx": gt_vel[:, 0], "vy": gt_vel[:, 1], "attribute": gt_attr,
               "num_lidar_pts": num_lidar, "num_radar_pts": num_radar}
    pred_cols = {"sample_token": tok(pred_sample[perm]), "label": np.asarray(tax.classes, dtype=object)[pred_label[perm]],
                 "score": score[perm], "x": pred_xyz[perm, 0], "y": pred_xyz[perm, 1], "z": pred_xyz[perm, 2],
                 "length": pred_lwh[perm, 0], "width": pred_lwh[perm, 1], "height": pred_lwh[perm, 2],
                 "yaw": pred_yaw[perm], "vx": pred_vel[perm, 0], "vy": pred_vel[perm, 1], "attribute": pred_attr[perm]}
    gt = _boxes_table(gt_cols, tax, Frame.GLOBAL, tokens, "sim.gt")
    pred = _boxes_table(pred_cols, tax, Frame.GLOBAL, tokens, "sim.pred")
    racks = _bike_racks(gt_cols, gt_sample, gt_label, tax, rng, tokens) if with_bike_racks else None
    return Case(gt=gt, pred=pred, frames=frames, bike_racks=racks)


def _bike_racks(gt_cols, gt_sample, gt_label, tax, rng, tokens) -> Table | None:
    cycles = [tax.index(c) for c in ("bicycle", "motorcycle") if c in tax.classes]
    idx = np.flatnonzero(np.isin(gt_label, cycles))
    idx = idx[rng.random(len(idx)) < 0.3]
    n = len(idx)
    cols = {"sample_token": np.asarray(tokens, dtype=object)[gt_sample[idx]],
            "label": np.full(n, "bicycle_rack", dtype=object), "x": gt_cols["x"][idx] + rng.normal(0, 0.5, n),
            "y": gt_cols["y"][idx] + rng.normal(0, 0.5, n), "z": gt_cols["z"][idx], "length": np.full(n, 3.0),
            "width": np.full(n, 1.5), "height": np.full(n, 2.5), "yaw": rng.uniform(-np.pi, np.pi, n),
            "vx": np.full(n, np.nan), "vy": np.full(n, np.nan)}
    return table_from_columns(cols, TableKind.BOXES3D, frame=Frame.GLOBAL, provenance=({"tool": "sim.racks"},),
                              samples=tokens)

"""Random long-tailed evaluation cases at any scale, vectorised.

``make_case`` draws ground truth around per-sample ego poses with a Zipf-like class frequency, and
predictions with the errors a detector makes: misses, localisation noise, sibling confusions,
duplicates, background false positives, tied scores, NaN velocities. Deterministic by seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lt3d.geometry import wrap_angle
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import Table, table_from_columns
from lt3d.taxonomy import Taxonomy, load_taxonomy

# Typical (length, width, height) per coarse class, metres.
_COARSE_SIZE = {"vehicle": (4.5, 1.9, 1.7), "pedestrian": (0.7, 0.7, 1.7), "movable": (0.6, 0.5, 1.0)}
_SIZE_OVERRIDE = {
    "truck": (7.0, 2.5, 3.0),
    "bus": (11.0, 2.9, 3.5),
    "trailer": (10.0, 2.7, 3.8),
    "construction_vehicle": (6.5, 2.8, 3.2),
    "bicycle": (1.8, 0.6, 1.3),
    "motorcycle": (2.1, 0.8, 1.5),
    "child": (0.5, 0.5, 1.2),
    "stroller": (1.0, 0.6, 1.1),
    "barrier": (2.2, 0.5, 1.0),
    "traffic_cone": (0.4, 0.4, 1.0),
    "debris": (0.8, 0.8, 0.4),
    "pushable_pullable": (0.8, 0.6, 1.0),
}
ATTRIBUTES = {
    "vehicle": ("vehicle.moving", "vehicle.parked", "vehicle.stopped"),
    "pedestrian": ("pedestrian.moving", "pedestrian.standing", "pedestrian.sitting_lying_down"),
    "cycle": ("cycle.with_rider", "cycle.without_rider"),
}


@dataclass(frozen=True)
class Case:
    gt: Table
    pred: Table
    frames: Table
    bike_racks: Table | None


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
    "car": 400,
    "adult": 160,
    "barrier": 120,
    "traffic_cone": 80,
    "truck": 70,
    "trailer": 20,
    "pushable_pullable": 24,
    "bus": 13,
    "construction_vehicle": 12,
    "motorcycle": 10,
    "bicycle": 9,
    "construction_worker": 9,
    "debris": 3,
    "emergency_vehicle": 2,
    "child": 1.6,
    "police_officer": 1.1,
    "stroller": 1.0,
    "personal_mobility": 0.7,
    "pedestrian": 170,
}


def long_tail_probs(tax: Taxonomy, exponent: float = 1.6) -> np.ndarray:
    """Class probabilities: nuScenes-like for nuScenes classes, Zipf-like in class order otherwise."""
    if all(c in NUSCENES_LIKE_FREQUENCY for c in tax.classes):
        p = np.array([NUSCENES_LIKE_FREQUENCY[c] for c in tax.classes], dtype=np.float64)
    else:
        p = 1.0 / np.arange(1, len(tax.classes) + 1) ** exponent
    result: np.ndarray = p / p.sum()
    return result


def _boxes_table(cols: dict[str, Any], tax: Taxonomy, frame: Frame, samples: tuple[str, ...], tool: str) -> Table:
    return table_from_columns(
        cols, TableKind.BOXES3D, frame=frame, taxonomy=tax.name, provenance=({"tool": tool},), samples=samples
    )


def make_frames(
    n_samples: int, rng: np.random.Generator, prefix: str = "sample"
) -> tuple[tuple[str, ...], Table, np.ndarray]:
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


def make_case(
    n_samples: int = 50,
    gt_per_sample: float = 30.0,
    preds_per_sample: int = 120,
    *,
    taxonomy: str = "nuscenes-lt3d",
    seed: int = 0,
    max_range_m: float = 60.0,
    empty_classes: int = 1,
    tie_fraction: float = 0.1,
    with_bike_racks: bool = True,
) -> Case:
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
    tokens, frames, ego = make_frames(n_samples, rng)
    probs = long_tail_probs(tax)
    if empty_classes:
        probs[np.argsort(probs)[:empty_classes]] = 0
        probs /= probs.sum()
    gt = _random_gt(tax, rng, ego, gt_per_sample, probs, max_range_m)
    pred = _random_predictions(tax, rng, ego, gt, preds_per_sample, gt_per_sample, max_range_m, tie_fraction)
    names = np.asarray(tax.classes, dtype=object)
    token_arr = np.asarray(tokens, dtype=object)
    gt_cols = {
        "sample_token": token_arr[gt["sample"]],
        "label": names[gt["label"]],
        **_box_columns(gt),
        "attribute": gt["attribute"],
        "num_lidar_pts": gt["num_lidar"],
        "num_radar_pts": gt["num_radar"],
    }
    pred_cols = {
        "sample_token": token_arr[pred["sample"]],
        "label": names[pred["label"]],
        "score": pred["score"],
        **_box_columns(pred),
        "attribute": pred["attribute"],
    }
    racks = _bike_racks(gt_cols, gt["sample"], gt["label"], tax, rng, tokens) if with_bike_racks else None
    return Case(
        gt=_boxes_table(gt_cols, tax, Frame.GLOBAL, tokens, "sim.gt"),
        pred=_boxes_table(pred_cols, tax, Frame.GLOBAL, tokens, "sim.pred"),
        frames=frames,
        bike_racks=racks,
    )


def _box_columns(boxes: dict[str, Any]) -> dict[str, Any]:
    xyz, lwh, vel = boxes["xyz"], boxes["lwh"], boxes["vel"]
    return {
        "x": xyz[:, 0],
        "y": xyz[:, 1],
        "z": xyz[:, 2],
        "length": lwh[:, 0],
        "width": lwh[:, 1],
        "height": lwh[:, 2],
        "yaw": boxes["yaw"],
        "vx": vel[:, 0],
        "vy": vel[:, 1],
    }


def _disc(rng: np.random.Generator, centres: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points uniform in a disc around each centre (z ~ 0.9 m), and their distance to it."""
    r = radius_m * np.sqrt(rng.random(len(centres)))
    a = rng.uniform(-np.pi, np.pi, len(centres))
    return centres + np.stack([r * np.cos(a), r * np.sin(a), rng.normal(0.9, 0.3, len(centres))], 1), r


def _random_gt(
    tax: Taxonomy, rng: np.random.Generator, ego: np.ndarray, per_sample: float, probs: np.ndarray, max_range_m: float
) -> dict[str, Any]:
    """GT arrays: long-tailed labels in a disc around each ego, 5% NaN velocities, 5% zero-point boxes."""
    sample = np.repeat(np.arange(len(ego)), rng.poisson(per_sample, len(ego)))
    n = len(sample)
    label = rng.choice(len(tax.classes), n, p=probs)
    xyz, radius = _disc(rng, ego[sample], max_range_m)
    vel = rng.normal(0, 2, (n, 2))
    vel[rng.random(n) < 0.05] = np.nan
    num_lidar = rng.poisson(np.maximum(1.0, 200.0 / (1 + radius)), n).astype(np.int32)
    num_lidar[rng.random(n) < 0.05] = 0
    return {
        "sample": sample,
        "label": label,
        "xyz": xyz,
        "lwh": class_sizes(tax)[label] * rng.uniform(0.85, 1.15, (n, 3)),
        "yaw": rng.uniform(-np.pi, np.pi, n),
        "vel": vel,
        "attribute": class_attributes(tax, label, rng),
        "num_lidar": num_lidar,
        "num_radar": (rng.random(n) < 0.3).astype(np.int32) * rng.integers(0, 3, n).astype(np.int32),
    }


def _random_predictions(
    tax: Taxonomy,
    rng: np.random.Generator,
    ego: np.ndarray,
    gt: dict[str, Any],
    per_sample: int,
    gt_per_sample: float,
    max_range_m: float,
    tie_fraction: float,
) -> dict[str, Any]:
    """Detected GT (noise, 20% sibling confusions), 15% duplicates, background FPs; capped per sample."""
    n_samples, n_cls = len(ego), len(tax.classes)
    det_src = np.flatnonzero(rng.random(len(gt["sample"])) < 0.8)
    src = np.concatenate([det_src, det_src[rng.random(len(det_src)) < 0.15]])
    n_fp = int(n_samples * max(1, per_sample - 1.2 * gt_per_sample))
    fp_sample = rng.integers(0, n_samples, n_fp)
    sigma = np.where(rng.random(len(src)) < 0.7, 0.3, 1.5)
    p_xyz = gt["xyz"][src] + rng.normal(0, 1, (len(src), 3)) * sigma[:, None] * [1, 1, 0.2]
    p_label = gt["label"][src].copy()
    lca = tax.lca_matrix
    for i in np.flatnonzero(rng.random(len(src)) < 0.2):
        siblings = np.flatnonzero(lca[p_label[i]] == 1)
        if len(siblings):
            p_label[i] = rng.choice(siblings)
    fp_xyz, _ = _disc(rng, ego[fp_sample], max_range_m)
    sample = np.concatenate([gt["sample"][src], fp_sample])
    label = np.concatenate([p_label, rng.integers(0, n_cls, n_fp)])
    n = len(sample)
    lwh = class_sizes(tax)[label] * rng.uniform(0.8, 1.2, (n, 3))
    yaw = np.concatenate([wrap_angle(gt["yaw"][src] + rng.normal(0, 0.3, len(src))), rng.uniform(-np.pi, np.pi, n_fp)])
    vel = np.concatenate([gt["vel"][src] + rng.normal(0, 0.5, (len(src), 2)), rng.normal(0, 2, (n_fp, 2))])
    vel[rng.random(n) < 0.05] = np.nan
    score = np.concatenate([rng.beta(4, 2, len(src)), rng.beta(1.5, 4, n_fp)])
    ties = rng.random(n) < tie_fraction
    score[ties] = np.round(score[ties], 2)
    attribute = class_attributes(tax, label, rng)
    # Keep the top scores of each sample; rows grouped by sample, shuffled inside a sample.
    keep = top_k_per_sample(sample, score, per_sample)
    keep = keep[np.lexsort((rng.random(len(keep)), sample[keep]))]
    xyz = np.concatenate([p_xyz, fp_xyz])
    return {
        "sample": sample[keep],
        "label": label[keep],
        "score": score[keep],
        "xyz": xyz[keep],
        "lwh": lwh[keep],
        "yaw": yaw[keep],
        "vel": vel[keep],
        "attribute": attribute[keep],
    }


def top_k_per_sample(sample: np.ndarray, score: np.ndarray, k: int) -> np.ndarray:
    """Sorted indices of the rows kept when each sample keeps its ``k`` highest scores."""
    if len(sample) == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort((-score, sample))
    starts = np.r_[0, np.cumsum(np.bincount(sample))][sample[order]]
    rank = np.arange(len(order)) - starts
    return np.sort(order[rank < k])


def _bike_racks(
    gt_cols: dict[str, Any],
    gt_sample: np.ndarray,
    gt_label: np.ndarray,
    tax: Taxonomy,
    rng: np.random.Generator,
    tokens: tuple[str, ...],
) -> Table | None:
    cycles = [tax.index(c) for c in ("bicycle", "motorcycle") if c in tax.classes]
    idx = np.flatnonzero(np.isin(gt_label, cycles))
    idx = idx[rng.random(len(idx)) < 0.3]
    n = len(idx)
    cols = {
        "sample_token": np.asarray(tokens, dtype=object)[gt_sample[idx]],
        "label": np.full(n, "bicycle_rack", dtype=object),
        "x": gt_cols["x"][idx] + rng.normal(0, 0.5, n),
        "y": gt_cols["y"][idx] + rng.normal(0, 0.5, n),
        "z": gt_cols["z"][idx],
        "length": np.full(n, 3.0),
        "width": np.full(n, 1.5),
        "height": np.full(n, 2.5),
        "yaw": rng.uniform(-np.pi, np.pi, n),
        "vx": np.full(n, np.nan),
        "vy": np.full(n, np.nan),
    }
    return table_from_columns(
        cols, TableKind.BOXES3D, frame=Frame.GLOBAL, provenance=({"tool": "sim.racks"},), samples=tokens
    )

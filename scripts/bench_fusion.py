"""Benchmark the fusion stages on a generated nuScenes-val-scale case, against brute force.

    python scripts/bench_fusion.py [--samples 6019] [--baseline-samples 600]

Case: 500 LiDAR and 300 RGB 3D detections per sample, 6 cameras with up to 50 2D detections each.
Prints the Filter and Rescore times, and the times of straightforward per-sample implementations
(a dense distance matrix per sample and class, as the public LT3D code does; per-sample numpy
projection and IoU matrices per camera) measured in the same run on the first N samples and
scaled linearly to the full case; both outputs are checked equal on that subset.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from scipy.spatial import distance_matrix


def brute_force_filter(lidar, rgb, radius_m, classes):
    """Per sample, per class: dense distances (LT3D's multimodal_filter), BEV."""
    keep = np.ones(len(lidar), dtype=bool)
    l_tok, r_tok = lidar.col("sample_token").astype(str), rgb.col("sample_token").astype(str)
    l_lab, r_lab = lidar.col("label").astype(str), rgb.col("label").astype(str)
    l_xy = np.stack([lidar.col("x"), lidar.col("y")], 1)
    r_xy = np.stack([rgb.col("x"), rgb.col("y")], 1)
    r_by_sample = {}
    for i, t in enumerate(r_tok):
        r_by_sample.setdefault(t, []).append(i)
    l_by_sample = {}
    for i, t in enumerate(l_tok):
        l_by_sample.setdefault(t, []).append(i)
    for token, rows in l_by_sample.items():
        rows = np.array(rows)
        rgb_rows = np.array(r_by_sample.get(token, []), dtype=int)
        for cls in classes:
            lid = rows[l_lab[rows] == cls]
            if len(lid) == 0:
                continue
            cand = rgb_rows[r_lab[rgb_rows] == cls] if len(rgb_rows) else rgb_rows
            if len(cand) == 0:
                keep[lid] = False
                continue
            keep[lid] = np.min(distance_matrix(r_xy[cand], l_xy[lid]), axis=0) < radius_m
    return keep


# The 12 edges of a box, by corner index (corners enumerated as the sign triples below).
_SIGNS = np.array([(sx, sy, sz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64) / 2
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                   if np.count_nonzero(_SIGNS[a] != _SIGNS[b]) == 1])


def _quat_rotation(table, cols):
    """(N,3,3) rotations from scalar-first quaternion columns, by scipy (not lt3d's geometry)."""
    from scipy.spatial.transform import Rotation

    q = np.stack([table.col(c).astype(np.float64) for c in cols], 1)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()


def brute_force_rescore_status(lidar, boxes2d, cameras, iou_threshold, near_m):
    """Per sample, per camera: numpy corner projection with near-plane clipping, IoU matrix.

    Written independently of lt3d's fusion code: camera poses and box rotations by scipy, corners,
    edges and the clipping here. Status per LiDAR box: 1 matched, 0 visible but unmatched, -1 unseen.
    """
    from scipy.spatial.transform import Rotation

    if all(lidar.has(c) for c in ("qw", "qx", "qy", "qz")):
        rot = _quat_rotation(lidar, ("qw", "qx", "qy", "qz"))
    else:
        rot = Rotation.from_euler("z", lidar.col("yaw").astype(np.float64)[:, None]).as_matrix()
    center = np.stack([lidar.col(c).astype(np.float64) for c in ("x", "y", "z")], 1)
    lwh = np.stack([lidar.col(c).astype(np.float64) for c in ("length", "width", "height")], 1)
    corners = np.einsum("nij,nkj->nki", rot, lwh[:, None, :] * _SIGNS[None]) + center[:, None]
    tokens = lidar.col("sample_token").astype(str)
    labels = lidar.col("label").astype(str)
    cam_rot = _quat_rotation(cameras, ("qw", "qx", "qy", "qz"))
    cam_t = np.stack([cameras.col(c).astype(np.float64) for c in ("tx", "ty", "tz")], 1)
    cam_tok, cam_name = cameras.col("sample_token").astype(str), cameras.col("camera").astype(str)
    d_tok, d_cam = boxes2d.col("sample_token").astype(str), boxes2d.col("camera").astype(str)
    d_box = np.stack([boxes2d.col(c) for c in ("x1", "y1", "x2", "y2")], 1).astype(np.float64)
    d_lab = boxes2d.col("label").astype(str)
    dets = {}
    for i, key in enumerate(zip(d_tok, d_cam)):
        dets.setdefault(key, []).append(i)
    by_sample = {}
    for i, t in enumerate(tokens):
        by_sample.setdefault(t, []).append(i)
    status = np.full(len(lidar), -1, np.int8)
    for k in range(len(cameras)):
        rows = np.array(by_sample.get(cam_tok[k], []), dtype=int)
        if len(rows) == 0:
            continue
        fx, fy, cx, cy = (float(cameras.col(c)[k]) for c in ("fx", "fy", "cx", "cy"))
        width, height = float(cameras.col("width")[k]), float(cameras.col("height")[k])
        cam = (corners[rows] - cam_t[k]) @ cam_rot[k]  # (n,8,3): world -> camera is R^T (p - t)
        z = cam[..., 2]
        a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
        za, zb = a[..., 2] - near_m, b[..., 2] - near_m
        cross = (za < 0) != (zb < 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = za / (za - zb)
            pts_edge = a + t[..., None] * (b - a)
        pts = np.concatenate([cam, pts_edge], 1)
        valid = np.concatenate([z >= near_m, cross], 1)
        depth = np.where(valid, np.concatenate([z, np.full(cross.shape, near_m)], 1), 1.0)
        u = fx * pts[..., 0] / depth + cx
        v = fy * pts[..., 1] / depth + cy
        x1 = np.where(valid, u, np.inf).min(1).clip(0, width)
        x2 = np.where(valid, u, -np.inf).max(1).clip(0, width)
        y1 = np.where(valid, v, np.inf).min(1).clip(0, height)
        y2 = np.where(valid, v, -np.inf).max(1).clip(0, height)
        vis = valid.any(1) & (x2 > x1) & (y2 > y1)
        status[rows[vis & (status[rows] < 0)]] = 0
        det_rows = np.array(dets.get((cam_tok[k], cam_name[k]), []), dtype=int)
        if len(det_rows) == 0 or not vis.any():
            continue
        db = d_box[det_rows]
        iw = np.minimum(x2[:, None], db[None, :, 2]) - np.maximum(x1[:, None], db[None, :, 0])
        ih = np.minimum(y2[:, None], db[None, :, 3]) - np.maximum(y1[:, None], db[None, :, 1])
        inter = np.where((iw > 0) & (ih > 0), iw * ih, 0.0)
        area = ((x2 - x1) * (y2 - y1))[:, None] + ((db[:, 2] - db[:, 0]) * (db[:, 3] - db[:, 1]))[None]
        iou = inter / np.where(area - inter > 0, area - inter, 1)
        same = labels[rows][:, None] == d_lab[det_rows][None]
        hit = vis & ((iou >= iou_threshold) & same).any(1)
        status[rows[hit]] = 1
    return status


def subset(table, tokens):
    return replace(table.filter(np.isin(table.col("sample_token").astype(str), tokens)), samples=None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=6019)
    parser.add_argument("--baseline-samples", type=int, default=600)
    parser.add_argument("--sweep-samples", type=int, default=1500)
    args = parser.parse_args()

    from lt3d.fusion import Evidence, Filter, Rescore
    from lt3d.sim.detectors import simulate_2d, simulate_lidar, simulate_rgb, simulate_world

    t0 = time.perf_counter()
    world = simulate_world(n_samples=args.samples, gt_per_sample=30, seed=0)
    lidar = simulate_lidar(world, max_per_sample=500)
    rgb = simulate_rgb(world, max_per_sample=300)
    boxes2d = simulate_2d(world, max_per_camera=50)
    print(f"case: {args.samples} samples, {len(lidar)} LiDAR, {len(rgb)} RGB 3D, {len(boxes2d)} 2D detections, "
          f"{len(world.cameras)} cameras (generated in {time.perf_counter() - t0:.1f} s)")
    stage = Filter.from_preset("nuscenes-lt3d", radius_m=4.0)
    warm_tokens = world.frames.col("sample_token")[:5].astype(str)
    stage(subset(lidar, warm_tokens), Evidence(rgb=subset(rgb, warm_tokens)))  # JIT/caches warm
    Rescore()(subset(lidar, warm_tokens), Evidence(boxes2d=subset(boxes2d, warm_tokens), cameras=world.cameras))

    t0 = time.perf_counter()
    filtered = stage(lidar, Evidence(rgb=rgb))
    t_filter = time.perf_counter() - t0
    print(f"ours Filter (KD-tree, all samples): {t_filter:.2f} s, kept {len(filtered.table)} of {len(lidar)}")
    t0 = time.perf_counter()
    rescored = Rescore()(lidar, Evidence(boxes2d=boxes2d, cameras=world.cameras))
    t_rescore = time.perf_counter() - t0
    print(f"ours Rescore (all {len(lidar)} LiDAR boxes x 6 cameras): {t_rescore:.2f} s, "
          f"{rescored.summaries[0].totals()}")

    tokens = world.frames.col("sample_token")[:args.baseline_samples].astype(str)
    small_l, small_r, small_b = subset(lidar, tokens), subset(rgb, tokens), subset(boxes2d, tokens)
    scale = len(lidar) / len(small_l)
    t0 = time.perf_counter()
    keep_bf = brute_force_filter(small_l, small_r, stage.radius_m, stage.classes)
    t_bf = time.perf_counter() - t0
    ours_small = stage.keep_mask(small_l, stage.nearest_rgb_distance(small_l, small_r, stage.radius_m))
    filtered_classes = np.isin(small_l.col("label").astype(str), stage.classes)
    same = np.array_equal(ours_small[filtered_classes], keep_bf[filtered_classes])
    print(f"brute-force filter on {len(tokens)} samples: {t_bf:.2f} s (same result: {same}); "
          f"scaled x{scale:.1f}: {t_bf * scale:.1f} s -> ours is {t_bf * scale / t_filter:.0f}x faster")
    t0 = time.perf_counter()
    status_bf = brute_force_rescore_status(small_l, small_b, world.cameras, 0.5, 0.1)
    t_bf_r = time.perf_counter() - t0
    status_ours = Rescore().match_status(small_l, Evidence(boxes2d=small_b, cameras=world.cameras))
    print(f"brute-force rescore on {len(tokens)} samples: {t_bf_r:.2f} s (same result: "
          f"{np.array_equal(status_bf, status_ours)}); scaled x{scale:.1f}: {t_bf_r * scale:.1f} s -> "
          f"ours is {t_bf_r * scale / t_rescore:.0f}x faster")

    sweep_cost(args.sweep_samples)


def sweep_cost(n_samples: int) -> None:
    """A 10-radius sweep against the cost of the evaluations it needs, on a smaller world."""
    from lt3d.eval import evaluate, load_config
    from lt3d.fusion import Filter
    from lt3d.fusion.sweep import sweep_radii
    from lt3d.sim.detectors import simulate_lidar, simulate_rgb, simulate_world

    world = simulate_world(n_samples=n_samples, gt_per_sample=30, seed=3)
    lidar, rgb = simulate_lidar(world, max_per_sample=500), simulate_rgb(world, max_per_sample=300)
    cfg = load_config("nuscenes-lt3d")
    # A warm evaluation (median of 3 after a first call that pays caches and page faults): the
    # sweep's evaluations run warm too, so a cold first call would flatter the ratio.
    evaluate(world.gt, lidar, cfg, frames=world.frames, bike_racks=world.bike_racks)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        evaluate(world.gt, lidar, cfg, frames=world.frames, bike_racks=world.bike_racks)
        times.append(time.perf_counter() - t0)
    t_eval = float(np.median(times))
    radii = [0.5, 1, 1.5, 2, 3, 4, 6, 8, 12, 16]
    t0 = time.perf_counter()
    sweep_radii(lidar, rgb, world.gt, world.frames, cfg, radii, Filter.from_preset("nuscenes-lt3d"),
                world.bike_racks, workers=2)
    t_sweep = time.perf_counter() - t0
    print(f"sweep of {len(radii)} radii + baseline on {n_samples} samples ({len(lidar)} LiDAR boxes): {t_sweep:.1f} s "
          f"with 2 workers; one warm evaluation of the unfiltered table: {t_eval:.2f} s; "
          f"sweep / (11 evaluations) = {t_sweep / (11 * t_eval):.2f}")


if __name__ == "__main__":
    main()

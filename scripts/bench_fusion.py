"""Benchmark the fusion stages on a generated nuScenes-val-scale case, against brute force.

    python scripts/bench_fusion.py [--samples 6019] [--baseline-samples 600]

Case: 500 LiDAR and 300 RGB 3D detections per sample, 6 cameras with up to 50 2D detections each.
Prints the Filter, Rescore and LateFusion times, and the times of straightforward per-sample
implementations written here, independently of lt3d's fusion code (a dense distance matrix per
sample and class, as the public LT3D code does; per-camera numpy projection with scipy rotations,
IoU matrices and scipy's assignment) measured in the same run on the first N samples and scaled
linearly to the full case; both outputs are checked equal on that subset. Then the whole
commands as a user runs them (``lt3d-fuse filter`` / ``rescore`` / ``latefuse`` on the case written as Parquet,
start-up and I/O included) next to the Parquet I/O floor (a fresh process that only reads the
same inputs and writes the same output with pyarrow), a 10-radius sweep against warm
evaluations, and the late-fusion calibration on a 1500-sample split.

    python scripts/bench_fusion.py --sections commands,sweep   # a subset of the sections
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from installed_bytecode import compile_lt3d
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
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8) if np.count_nonzero(_SIGNS[a] != _SIGNS[b]) == 1])


def _quat_rotation(table, cols):
    """(N,3,3) rotations from scalar-first quaternion columns, by scipy (not lt3d's geometry)."""
    from scipy.spatial.transform import Rotation

    q = np.stack([table.col(c).astype(np.float64) for c in cols], 1)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()


def projected_per_camera(lidar, cameras, near_m):
    """Yield (camera row, camera name, sample token, LiDAR rows, (n,4) image boxes, (n,) visible),
    camera by camera: numpy corner projection with near-plane clipping.

    Written independently of lt3d's fusion code: camera poses and box rotations by scipy, corners,
    edges and the clipping here.
    """
    from scipy.spatial.transform import Rotation

    if all(lidar.has(c) for c in ("qw", "qx", "qy", "qz")):
        rot = _quat_rotation(lidar, ("qw", "qx", "qy", "qz"))
    else:
        rot = Rotation.from_euler("z", lidar.col("yaw").astype(np.float64)[:, None]).as_matrix()
    center = np.stack([lidar.col(c).astype(np.float64) for c in ("x", "y", "z")], 1)
    lwh = np.stack([lidar.col(c).astype(np.float64) for c in ("length", "width", "height")], 1)
    corners = np.einsum("nij,nkj->nki", rot, lwh[:, None, :] * _SIGNS[None]) + center[:, None]
    cam_rot = _quat_rotation(cameras, ("qw", "qx", "qy", "qz"))
    cam_t = np.stack([cameras.col(c).astype(np.float64) for c in ("tx", "ty", "tz")], 1)
    cam_tok, cam_name = cameras.col("sample_token").astype(str), cameras.col("camera").astype(str)
    by_sample = {}
    for i, t in enumerate(lidar.col("sample_token").astype(str)):
        by_sample.setdefault(t, []).append(i)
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
        yield k, cam_name[k], cam_tok[k], rows, np.stack([x1, y1, x2, y2], 1), vis


def _iou(a, b):
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.where((iw > 0) & (ih > 0), iw * ih, 0.0)
    area = ((a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]))[:, None] + ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]))[None]
    return inter / np.where(area - inter > 0, area - inter, 1)


def _dets_by_camera(boxes2d):
    d_tok, d_cam = boxes2d.col("sample_token").astype(str), boxes2d.col("camera").astype(str)
    dets = {}
    for i, key in enumerate(zip(d_tok, d_cam)):
        dets.setdefault(key, []).append(i)
    box = np.stack([boxes2d.col(c) for c in ("x1", "y1", "x2", "y2")], 1).astype(np.float64)
    return dets, box, boxes2d.col("label").astype(str), boxes2d.col("score").astype(np.float64)


def brute_force_rescore_status(lidar, boxes2d, cameras, iou_threshold, near_m):
    """Per sample, per camera: the projection above and an IoU matrix. Status per LiDAR box:
    1 matched, 0 visible but unmatched, -1 unseen.
    """
    labels = lidar.col("label").astype(str)
    dets, d_box, d_lab, _ = _dets_by_camera(boxes2d)
    status = np.full(len(lidar), -1, np.int8)
    for _, name, token, rows, box, vis in projected_per_camera(lidar, cameras, near_m):
        status[rows[vis & (status[rows] < 0)]] = 0
        det_rows = np.array(dets.get((token, name), []), dtype=int)
        if len(det_rows) == 0 or not vis.any():
            continue
        iou = _iou(box, d_box[det_rows])
        same = labels[rows][:, None] == d_lab[det_rows][None]
        hit = vis & ((iou >= iou_threshold) & same).any(1)
        status[rows[hit]] = 1
    return status


def brute_force_latefusion(
    lidar, boxes2d, cameras, c, prior, iou_threshold=0.5, min_lidar=0.1, min_2d=0.2, factor=0.3, near_m=0.1
):
    """The follow-up's late fusion (relabel always), per camera with scipy's assignment on the
    projection above: (kept rows, their scores, their labels).
    """
    from scipy.optimize import linear_sum_assignment

    s3_all = lidar.col("score").astype(np.float64)
    kept = s3_all > min_lidar
    labels = lidar.col("label").astype(str)
    score, label = s3_all.copy(), labels.astype(object).copy()
    best = np.full(len(lidar), -np.inf)
    visible = np.zeros(len(lidar), bool)
    dets, d_box, d_lab, d_score = _dets_by_camera(boxes2d)
    for _, name, token, rows, box, vis in projected_per_camera(lidar.filter(kept), cameras, near_m):
        rows_all = np.flatnonzero(kept)[rows]
        visible[rows_all[vis]] = True
        det_rows = np.array([d for d in dets.get((token, name), []) if d_score[d] >= min_2d], dtype=int)
        if len(det_rows) == 0 or not vis.any():
            continue
        iou = np.where(vis[:, None], _iou(box, d_box[det_rows]), 0.0)
        r, col = linear_sum_assignment(np.where(iou > iou_threshold, iou - iou_threshold, 0.0), maximize=True)
        for i, j in zip(r, col):
            if iou[i, j] <= iou_threshold:
                continue
            row, det = rows_all[i], det_rows[j]
            s3, s2, n2 = s3_all[row], d_score[det], d_lab[det]
            if labels[row] == n2:
                a, b, p = min(c[n2] * s2, 1 - 1e-6), min(s3, 1 - 1e-6), prior
                fused = (a * b / p) / (a * b / p + (1 - a) * (1 - b) / (1 - p))
            else:
                fused = s2
            if fused > best[row]:
                best[row], score[row], label[row] = fused, fused, n2
    unmatched = visible & ~np.isfinite(best)
    score[unmatched] = s3_all[unmatched] * factor
    return np.flatnonzero(kept), score[kept], label[kept]


def subset(table, tokens):
    return replace(table.filter(np.isin(table.col("sample_token").astype(str), tokens)), samples=None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=6019)
    parser.add_argument("--baseline-samples", type=int, default=600)
    parser.add_argument("--sweep-samples", type=int, default=1500)
    parser.add_argument(
        "--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {','.join(SECTIONS)}"
    )
    parser.add_argument("--repeats", type=int, default=3, help="timed runs of each whole command (median)")
    args = parser.parse_args()
    sections = set(args.sections.split(","))
    if sections - set(SECTIONS):
        parser.error(f"unknown sections {sorted(sections - set(SECTIONS))}; choose from {', '.join(SECTIONS)}")
    print(compile_lt3d(), flush=True)
    if sections & {"stages", "latefusion", "commands"}:
        from lt3d.sim.detectors import simulate_2d, simulate_lidar, simulate_rgb, simulate_world

        t0 = time.perf_counter()
        world = simulate_world(n_samples=args.samples, gt_per_sample=30, seed=0)
        lidar = simulate_lidar(world, max_per_sample=500)
        rgb = simulate_rgb(world, max_per_sample=300)
        boxes2d = simulate_2d(world, max_per_camera=50)
        print(
            f"case: {args.samples} samples, {len(lidar)} LiDAR, {len(rgb)} RGB 3D, {len(boxes2d)} 2D detections, "
            f"{len(world.cameras)} cameras (generated in {time.perf_counter() - t0:.1f} s)"
        )
        tokens = world.frames.col("sample_token")[: args.baseline_samples].astype(str)
    if "stages" in sections:
        stage_costs(lidar, rgb, boxes2d, world, tokens)
    if "latefusion" in sections:
        late_fusion_cost(lidar, boxes2d, world.cameras, tokens)
    if "commands" in sections:
        whole_commands(lidar, rgb, boxes2d, world.cameras, args.repeats)
    if "sweep" in sections:
        sweep_cost(args.sweep_samples)
    if "calibrate" in sections:
        calibrate_cost(args.sweep_samples)


def stage_costs(lidar, rgb, boxes2d, world, tokens) -> None:
    """Filter and Rescore in-process on the whole case; the brute-force references on ``tokens``."""
    from lt3d.fusion import Evidence, Filter, LateFusion, Rescore

    stage = Filter.from_preset("nuscenes-lt3d", radius_m=4.0)
    warm_tokens = tokens[:5]
    stage(subset(lidar, warm_tokens), Evidence(rgb=subset(rgb, warm_tokens)))  # JIT/caches warm
    Rescore()(subset(lidar, warm_tokens), Evidence(boxes2d=subset(boxes2d, warm_tokens), cameras=world.cameras))
    LateFusion.from_preset("lt3d-lf")(
        subset(lidar, warm_tokens), Evidence(boxes2d=subset(boxes2d, warm_tokens), cameras=world.cameras)
    )

    t0 = time.perf_counter()
    filtered = stage(lidar, Evidence(rgb=rgb))
    t_filter = time.perf_counter() - t0
    print(f"ours Filter (KD-tree, all samples): {t_filter:.2f} s, kept {len(filtered.table)} of {len(lidar)}")
    t0 = time.perf_counter()
    rescored = Rescore()(lidar, Evidence(boxes2d=boxes2d, cameras=world.cameras))
    t_rescore = time.perf_counter() - t0
    print(
        f"ours Rescore (all {len(lidar)} LiDAR boxes x 6 cameras): {t_rescore:.2f} s, {rescored.summaries[0].totals()}"
    )

    small_l, small_r, small_b = subset(lidar, tokens), subset(rgb, tokens), subset(boxes2d, tokens)
    scale = len(lidar) / len(small_l)
    t0 = time.perf_counter()
    keep_bf = brute_force_filter(small_l, small_r, stage.radius_m, stage.classes)
    t_bf = time.perf_counter() - t0
    ours_small = stage.keep_mask(small_l, stage.nearest_rgb_distance(small_l, small_r, stage.radius_m))
    filtered_classes = np.isin(small_l.col("label").astype(str), stage.classes)
    same = np.array_equal(ours_small[filtered_classes], keep_bf[filtered_classes])
    print(
        f"brute-force filter on {len(tokens)} samples: {t_bf:.2f} s (same result: {same}); "
        f"scaled x{scale:.1f}: {t_bf * scale:.1f} s -> ours is {t_bf * scale / t_filter:.0f}x faster"
    )
    t0 = time.perf_counter()
    status_bf = brute_force_rescore_status(small_l, small_b, world.cameras, 0.5, 0.1)
    t_bf_r = time.perf_counter() - t0
    status_ours = Rescore().match_status(small_l, Evidence(boxes2d=small_b, cameras=world.cameras))
    print(
        f"brute-force rescore on {len(tokens)} samples: {t_bf_r:.2f} s (same result: "
        f"{np.array_equal(status_bf, status_ours)}); scaled x{scale:.1f}: {t_bf_r * scale:.1f} s -> "
        f"ours is {t_bf_r * scale / t_rescore:.0f}x faster"
    )


SECTIONS = ("stages", "latefusion", "commands", "sweep", "calibrate")

# The Parquet I/O floor of a command: read the inputs' columns and write the output's rows, with
# pyarrow alone, in a fresh process (what any implementation reading and writing Parquet pays).
IO_FLOOR = """
import sys
import pyarrow.parquet as pq
*inputs, out, rows = sys.argv[1:]
tables = [pq.ParquetFile(path).read() for path in inputs]
pq.write_table(tables[0].slice(0, int(rows)), out)
"""


FILTER_RADIUS_M = 4.0  # the whole-command filter's radius (with the nuscenes-lt3d preset's classes)

SCIPY_SPATIAL_IMPORT = """
import time
import numpy, pyarrow  # the command has these already when it reaches the filter
t0 = time.perf_counter()
import scipy.spatial
print(time.perf_counter() - t0)
"""


def kdtree_floor(lidar, rgb, classes, radius_m: float, repeats: int) -> float:
    """The neighbour search the filter cannot avoid, in-process, median of ``repeats``: one
    ``cKDTree`` over the RGB boxes of the filtered classes (BEV + a group axis per (sample, class),
    the filter's own construction) and the LiDAR boxes' bounded nearest-neighbour query, on arrays
    prepared here with pyarrow, not with lt3d's fusion code.
    """
    import pyarrow as pa
    import pyarrow.compute as pc
    from scipy.spatial import cKDTree

    def column(table, name):
        return table.data.column(name).combine_chunks()

    n_lidar = len(lidar)
    tokens = pc.dictionary_encode(pa.concat_arrays([column(lidar, "sample_token"), column(rgb, "sample_token")]))
    labels = pa.concat_arrays([column(lidar, "label"), column(rgb, "label")])
    class_code = pc.fill_null(pc.index_in(labels, value_set=pa.array(list(classes), pa.string())), -1).to_numpy()
    group = tokens.indices.to_numpy().astype(np.int64) * len(classes) + class_code
    filtered = class_code >= 0
    xy = np.concatenate([np.stack([lidar.col("x"), lidar.col("y")], 1), np.stack([rgb.col("x"), rgb.col("y")], 1)])
    points = np.column_stack([xy.astype(np.float64), group * 1.0e6])
    queries, data = points[:n_lidar][filtered[:n_lidar]], points[n_lidar:][filtered[n_lidar:]]

    def search():
        tree = cKDTree(data, balanced_tree=False, compact_nodes=False)
        tree.query(queries, k=1, distance_upper_bound=radius_m, workers=-1)

    from bench_eval import median_time  # the same in-process timing as the eval benchmark

    return median_time(search, repeats)[0]


def whole_commands(lidar, rgb, boxes2d, cameras, repeats: int) -> None:
    """``lt3d-fuse filter``, ``rescore`` and ``latefuse`` as whole processes on the case written as Parquet, next
    to the I/O floor of the same files (median of ``repeats``).
    """
    import pyarrow.parquet as pq
    from bench_eval import LT3D_FUSE, timed_process  # the same whole-process timing as the eval benchmark

    from lt3d.tables.io import write_parquet

    def median_process(cmd: list[str]) -> float:
        return float(np.median([timed_process(cmd) for _ in range(repeats)]))

    with tempfile.TemporaryDirectory(prefix="lt3d-bench-fusion-") as tmp:
        tmp = Path(tmp)
        paths = {name: tmp / f"{name}.parquet" for name in ("lidar", "rgb", "boxes2d", "cameras")}
        for name, table in zip(paths, (lidar, rgb, boxes2d, cameras)):
            write_parquet(table, paths[name])
        commands = {
            "filter": (
                [
                    "filter",
                    "--lidar",
                    paths["lidar"],
                    "--rgb",
                    paths["rgb"],
                    "--preset",
                    "nuscenes-lt3d",
                    "--radius",
                    str(FILTER_RADIUS_M),
                ],
                [paths["lidar"], paths["rgb"]],
            ),
            "rescore": (
                ["rescore", "--lidar", paths["lidar"], "--boxes2d", paths["boxes2d"], "--cameras", paths["cameras"]],
                [paths["lidar"], paths["boxes2d"], paths["cameras"]],
            ),
            "latefuse": (
                [
                    "latefuse",
                    "--lidar",
                    paths["lidar"],
                    "--boxes2d",
                    paths["boxes2d"],
                    "--cameras",
                    paths["cameras"],
                    "--preset",
                    "lt3d-lf",
                ],
                [paths["lidar"], paths["boxes2d"], paths["cameras"]],
            ),
        }
        for name, (args, inputs) in commands.items():
            out = tmp / f"{name}_out.parquet"
            # --overwrite: the repeats write the same output (a first run refuses to replace a file).
            t_cmd = median_process([LT3D_FUSE, *map(str, args), "-o", str(out), "--overwrite", "-q"])
            rows = pq.read_metadata(out).num_rows
            t_floor = median_process(
                [sys.executable, "-c", IO_FLOOR, *map(str, inputs), str(tmp / "floor.parquet"), str(rows)]
            )
            print(
                f"whole command `lt3d-fuse {name}` ({rows} rows out): {t_cmd:.2f} s (median of {repeats}); "
                f"Parquet I/O floor of the same files {t_floor:.2f} s; command / floor = {t_cmd / t_floor:.1f}",
                flush=True,
            )
            if name == "filter":
                from lt3d.fusion import Filter

                preset = Filter.from_preset("nuscenes-lt3d", radius_m=FILTER_RADIUS_M)
                t_tree = kdtree_floor(lidar, rgb, preset.classes, preset.radius_m, repeats)
                t_import = float(
                    np.median(
                        [
                            float(
                                subprocess.run(
                                    [sys.executable, "-c", SCIPY_SPATIAL_IMPORT],
                                    check=True,
                                    capture_output=True,
                                    text=True,
                                ).stdout
                            )
                            for _ in range(repeats)
                        ]
                    )
                )
                print(
                    f"  the filter's KD-tree floor: `import scipy.spatial` {t_import:.2f} s (fresh process) + "
                    f"cKDTree build and bounded query of the same points {t_tree:.2f} s (in-process); "
                    f"I/O floor + KD-tree floor = {t_floor + t_import + t_tree:.2f} s",
                    flush=True,
                )


def late_fusion_cost(lidar, boxes2d, cameras, tokens) -> None:
    """LateFusion (lt3d-lf preset) on the whole case; the reference on the first samples."""
    from lt3d.fusion import Evidence, LateFusion

    stage = LateFusion.from_preset("lt3d-lf")
    cal = stage.active_calibration
    t0 = time.perf_counter()
    result = stage(lidar, Evidence(boxes2d=boxes2d, cameras=cameras))
    t_ours = time.perf_counter() - t0
    print(
        f"ours LateFusion (lt3d-lf; all {len(lidar)} LiDAR boxes x 6 cameras): {t_ours:.2f} s, "
        f"{result.summaries[0].totals()}"
    )
    small_l, small_b = subset(lidar, tokens), subset(boxes2d, tokens)
    t0 = time.perf_counter()
    _, score_bf, label_bf = brute_force_latefusion(
        small_l, small_b, cameras, {k: v.c for k, v in cal.classes.items()}, 0.1
    )
    t_bf = time.perf_counter() - t0
    ours = stage(small_l, Evidence(boxes2d=small_b, cameras=cameras)).table
    # Scores compared to float32 precision: the schema stores score as float32.
    same = (
        len(ours) == len(score_bf)
        and np.allclose(ours.col("score"), score_bf, rtol=1e-6, atol=1e-7)
        and list(ours.col("label")) == list(label_bf)
    )
    scale = len(lidar) / len(small_l)
    print(
        f"per-sample late-fusion reference on {len(tokens)} samples: {t_bf:.2f} s (same result: {same}); "
        f"scaled x{scale:.1f}: {t_bf * scale:.1f} s -> ours is {t_bf * scale / t_ours:.0f}x faster"
    )
    # The IJCV release's rule: class-relaxed matching (IoU, IoA, centre) and the corner projection.
    ijcv = LateFusion.from_preset("lt3d-lf-ijcv")
    t0 = time.perf_counter()
    result = ijcv(lidar, Evidence(boxes2d=boxes2d, cameras=cameras))
    t_ijcv = time.perf_counter() - t0
    print(
        f"ours LateFusion (lt3d-lf-ijcv; all {len(lidar)} LiDAR boxes x 6 cameras): {t_ijcv:.2f} s "
        f"({t_ijcv / t_ours:.2f}x lt3d-lf's), {result.summaries[0].totals()}"
    )


def calibrate_cost(n_samples: int) -> None:
    """The coordinate-search calibration on an n-sample split (all 18 classes)."""
    from lt3d.fusion import Evidence, LateFusion
    from lt3d.fusion.calibration_fit import fit_coordinate
    from lt3d.sim.detectors import simulate_2d, simulate_lidar, simulate_world

    world = simulate_world(n_samples=n_samples, gt_per_sample=30, seed=5)
    lidar, boxes2d = simulate_lidar(world, max_per_sample=500), simulate_2d(world, max_per_camera=50)
    tuned = []
    t0 = time.perf_counter()
    fit_coordinate(
        LateFusion.from_preset("lt3d-lf"),
        lidar,
        Evidence(boxes2d=boxes2d, cameras=world.cameras),
        world.gt,
        world.frames,
        world.bike_racks,
        progress=lambda cls, c0, c1: tuned.append(c0 != c1),
    )
    print(
        f"calibrate (coordinate search, {len(tuned)} classes searched, {sum(tuned)} changed) on {n_samples} samples "
        f"({len(lidar)} LiDAR, {len(boxes2d)} 2D boxes): {time.perf_counter() - t0:.1f} s"
    )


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
    sweep_radii(
        lidar, rgb, world.gt, world.frames, cfg, radii, Filter.from_preset("nuscenes-lt3d"), world.bike_racks, workers=2
    )
    t_sweep = time.perf_counter() - t0
    print(
        f"sweep of {len(radii)} radii + baseline on {n_samples} samples ({len(lidar)} LiDAR boxes): {t_sweep:.1f} s "
        f"with 2 workers; one warm evaluation of the unfiltered table: {t_eval:.2f} s; "
        f"sweep / (11 evaluations) = {t_sweep / (11 * t_eval):.2f}"
    )


if __name__ == "__main__":
    main()

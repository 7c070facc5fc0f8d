"""Detector benchmarks on CPU: pillarisation, BEV NMS and ROI align against straightforward
references (checked equal, with the ratio); training samples/s and inference ms per sample of each
LiDAR detector preset, training images/s and inference ms per image of each camera detector
preset, with peak RSS; eval2d against pycocotools on a val-scale case (side by side, same numbers);
the LiDAR detectors' training-sample loading (read, paste, targets) against dense baselines.

Usage: python scripts/bench_detectors.py [--dataroot WORLD] [--presets tiny,small] [--threads N]
           [--sections pillars,nms,lidar,roi,camera,eval2d,loading] [--eval2d-samples 6019]

With ``--dataroot`` (a world written with ``--sweeps 10``, e.g. ``lt3d-fuse synth --sweeps 10``)
the frames are real 10-sweep samples of its val split; otherwise random points of the same size.
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import shapely.geometry as sg
import torch

REPO = Path(__file__).resolve().parents[1]


def timed(fn, repeat: int = 5) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def loop_pillarise(points: np.ndarray, x0: float, y0: float, pillar: float, nx: int, ny: int):
    """Reference: one point at a time into a dict of cells (count and coordinate sums). The cell
    index is computed in float32, as the tensors are (float64 would move points that lie within
    rounding of a cell border).
    """
    cells: dict[int, list[float]] = {}
    kept = []
    f32 = np.float32
    for x, y, z, _i, _t in points.tolist():
        if not (x0 <= x < -x0 and y0 <= y < -y0 and -5.0 <= z < 3.0):
            continue
        ix, iy = int((f32(x) - f32(x0)) / f32(pillar)), int((f32(y) - f32(y0)) / f32(pillar))
        if not (0 <= ix < nx and 0 <= iy < ny):
            continue
        key = iy * nx + ix
        acc = cells.setdefault(key, [0.0, 0.0, 0.0, 0.0])
        acc[0] += 1
        acc[1] += x
        acc[2] += y
        acc[3] += z
        kept.append(key)
    return kept, cells


def shapely_nms(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, threshold: float) -> set[int]:
    """Reference: per class, greedy NMS with shapely polygon IoU between every pair it needs."""

    def poly(b):
        x, y, length, w, yaw = b
        c, s = math.cos(yaw), math.sin(yaw)
        return sg.Polygon(
            [
                (x + c * dx - s * dy, y + s * dx + c * dy)
                for dx, dy in ((length / 2, w / 2), (-length / 2, w / 2), (-length / 2, -w / 2), (length / 2, -w / 2))
            ]
        )

    polys = [poly(b) for b in boxes]
    kept: set[int] = set()
    for c in np.unique(labels):
        idx = sorted(np.flatnonzero(labels == c), key=lambda i: (-scores[i], i))
        keep: list[int] = []
        for i in idx:
            ok = True
            for j in keep:
                inter = polys[i].intersection(polys[j]).area
                if inter / (polys[i].area + polys[j].area - inter) > threshold:
                    ok = False
                    break
            if ok:
                keep.append(i)
        kept |= set(int(i) for i in keep)
    return kept


def frames(dataroot: Path | None, n: int, nsweeps: int) -> list[np.ndarray]:
    if dataroot is None:
        rng = np.random.default_rng(0)
        return [
            np.column_stack(
                [
                    rng.uniform(-60, 60, (247_000, 2)),
                    rng.uniform(-3, 2, 247_000),
                    rng.uniform(0, 255, 247_000),
                    rng.uniform(0, 0.45, 247_000),
                ]
            ).astype(np.float32)
            for _ in range(n)
        ]
    from lt3d.data.nuscenes import NuScenesDataset
    from lt3d.data.nuscenes_version import resolve_version

    ds = NuScenesDataset(dataroot, resolve_version(dataroot, None))
    tokens = ds.split_samples("val")[:n]
    return [ds.lidar_points(t, nsweeps) for t in tokens]


def bench_pillars(points: np.ndarray) -> None:
    from lt3d.detectors.ops.pillars import PillarGrid, pillarise

    grid = PillarGrid(pillar_m=0.2)
    nx, ny = grid.size_xy
    pts = torch.from_numpy(points)
    batch = torch.zeros(len(pts), dtype=torch.long)
    t_ours, p = timed(lambda: pillarise(pts, batch, 1, grid))
    t0 = time.perf_counter()
    kept, cells = loop_pillarise(points, -51.2, -51.2, 0.2, nx, ny)
    t_ref = time.perf_counter() - t0
    count = np.zeros(nx * ny)
    for key, acc in cells.items():
        count[key] = acc[0]
    same = (p.cell.numpy().tolist() == kept) and np.array_equal(p.count.numpy(), count)
    print(
        f"pillarisation of {len(points)} points (0.2 m, {nx}x{ny}): ours {1000 * t_ours:.1f} ms, "
        f"Python loop {1000 * t_ref:.0f} ms, equal={same}, ratio {t_ref / t_ours:.0f}x"
    )


def bench_nms() -> None:
    from lt3d.bev_iou import nms_per_class

    rng = np.random.default_rng(1)
    n = 1000
    centers = rng.uniform(-50, 50, (60, 2))
    xy = centers[rng.integers(0, 60, n)] + rng.normal(0, 0.6, (n, 2))
    boxes = np.column_stack([xy, rng.uniform(0.4, 5, n), rng.uniform(0.4, 2.5, n), rng.uniform(-math.pi, math.pi, n)])
    scores = rng.uniform(0.1, 1, n)
    labels = rng.integers(0, 18, n)
    t_ours, kept = timed(lambda: nms_per_class(boxes, scores, labels, 0.2))
    t0 = time.perf_counter()
    ref = shapely_nms(boxes, scores, labels, 0.2)
    t_ref = time.perf_counter() - t0
    print(
        f"BEV NMS within classes, {n} boxes / 18 classes: ours {1000 * t_ours:.1f} ms, shapely pairwise "
        f"{1000 * t_ref:.0f} ms, equal={set(kept.tolist()) == ref}, ratio {t_ref / t_ours:.0f}x"
    )


def bench_models(points_list: list[np.ndarray], presets: list[str], repeat: int) -> None:
    from lt3d.detectors import registry
    from lt3d.detectors.base import ClassStats
    from lt3d.detectors.data.dataset import collate, crop_points
    from lt3d.taxonomy import load_taxonomy

    tax = load_taxonomy("nuscenes-lt3d")
    rng = np.random.default_rng(2)
    stats = ClassStats(rng.uniform(0.5, 5, (18, 3)), np.full(18, -1.0), np.ones(18))
    boxes = np.column_stack(
        [
            rng.uniform(-45, 45, (70, 2)),
            np.full(70, -1.0),
            rng.uniform(0.4, 5, (70, 3)),
            rng.uniform(-3, 3, 70),
            rng.normal(0, 2, (70, 2)),
        ]
    ).astype(np.float32)
    labels = rng.integers(0, 18, 70)
    for name in ("centerpoint", "pointpillars"):
        plugin = registry.get(name)
        for preset in presets:
            cfg = plugin.presets()[preset]
            torch.manual_seed(0)
            model = plugin.build(cfg, tax, stats)
            nsweeps = cfg.train.nsweeps
            pts = [crop_points(p[p[:, 4] < 0.05 * nsweeps - 0.025], model.grid) for p in points_list]
            bs = cfg.train.batch_size
            items = []
            for k in range(bs):
                item = {"points": torch.from_numpy(pts[k % len(pts)])}
                item.update({key: torch.from_numpy(v) for key, v in model.targets(boxes, labels).items()})
                items.append(item)
            batch = collate(items)
            opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
            model.train()

            def step():
                losses = model.loss(model(batch["points"], batch["batch_index"], bs), batch)
                opt.zero_grad()
                losses["loss"].backward()
                opt.step()

            step()  # warm-up
            t_train, _ = timed(step, repeat)
            model.eval()
            one = collate([{"points": torch.from_numpy(pts[0])}])

            def infer():
                with torch.inference_mode():
                    return model.detect(model(one["points"], one["batch_index"], 1))

            infer()
            t_inf, _ = timed(infer, repeat)
            print(
                f"{name:12s} {preset:5s}: {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M params, "
                f"{len(pts[0])} points/sample ({nsweeps} sweeps), train {bs / t_train:.1f} samples/s "
                f"(batch {bs}, {t_train:.2f} s/step), inference {1000 * t_inf:.0f} ms/sample, "
                f"peak RSS {peak_rss_gib():.2f} GiB"
            )


def bench_roi_align() -> None:
    import sys

    sys.path.insert(0, str(REPO))
    from lt3d.detectors.ops.boxes2d import roi_align
    from tests.support.references import brute_roi_align

    rng = np.random.default_rng(3)
    feature = rng.normal(size=(2, 64, 57, 100)).astype(np.float32)
    xy = rng.uniform(0, 380, (256, 2))
    rois = np.column_stack([xy, xy + rng.uniform(4, 120, (256, 2))])
    batch = rng.integers(0, 2, 256)
    ft, rt, bt = torch.from_numpy(feature), torch.from_numpy(rois.astype(np.float32)), torch.from_numpy(batch)
    t_ours, got = timed(lambda: roi_align(ft, rt, bt, stride=4, output_size=7))
    n_ref = 16  # the loops are slow: time a subset and scale per ROI
    t0 = time.perf_counter()
    ref = [
        brute_roi_align(feature[batch[r]].astype(np.float64), rois[r].astype(np.float32).astype(np.float64), 4, 7, 2)
        for r in range(n_ref)
    ]
    t_ref = (time.perf_counter() - t0) / n_ref * len(rois)
    err = max(float(np.abs(got[r].numpy() - ref[r]).max()) for r in range(n_ref))
    print(
        f"ROI align, 256 ROIs x 64 channels, 7x7, stride 4: ours {1000 * t_ours:.1f} ms, Python loops "
        f"{1000 * t_ref:.0f} ms (timed on {n_ref} ROIs, scaled), max |diff| {err:.1e} (float32), "
        f"ratio {t_ref / t_ours:.0f}x"
    )


def bench_camera_models(presets: list[str], repeat: int) -> None:
    from lt3d.detectors import registry
    from lt3d.detectors.base import ClassStats
    from lt3d.detectors.data.image_dataset import collate_images
    from lt3d.detectors.types import CameraFrame
    from lt3d.taxonomy import load_taxonomy

    tax = load_taxonomy("nuscenes-lt3d")
    rng = np.random.default_rng(4)
    stats = ClassStats(rng.uniform(0.5, 5, (18, 3)), np.full(18, -1.0), np.ones(18))
    for name in ("fcos3d", "centernet2"):
        plugin = registry.get(name)
        for preset in presets:
            cfg = plugin.presets()[preset]
            torch.manual_seed(0)
            model = plugin.build(cfg, tax, stats)
            w, h = cfg.image_wh
            k = np.array([[316.6 * w / 400, 0, w / 2], [0, 316.6 * w / 400, h / 2], [0, 0, 1]])
            n = 12  # GT objects per image
            xyz = np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-1, 1, n), rng.uniform(6, 40, n)])
            lwh = rng.uniform(0.5, 4.5, (n, 3))
            boxes = np.column_stack([xyz, lwh, rng.uniform(-3, 3, n), np.zeros((n, 2))]).astype(np.float32)
            uv = np.column_stack([k[0, 0] * xyz[:, 0] / xyz[:, 2] + k[0, 2], k[1, 1] * xyz[:, 1] / xyz[:, 2] + k[1, 2]])
            half = k[0, 0] * lwh[:, :2] / xyz[:, 2:3] / 2
            b2d = np.clip(np.column_stack([uv - half, uv + half]), 0, [w, h, w, h]).astype(np.float32)
            items = []
            for _ in range(cfg.train.batch_size):
                img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
                frame = CameraFrame(
                    "s", "CAM_FRONT", img, k, np.eye(4), boxes, rng.integers(0, 18, n), b2d, np.full(n, -1)
                )
                item = {
                    "image": torch.from_numpy(img).permute(2, 0, 1).contiguous(),
                    "intrinsic": torch.from_numpy(k.astype(np.float32)),
                }
                item.update({key: torch.from_numpy(v) for key, v in model.targets(frame).items()})
                items.append(item)
            batch = collate_images(items)
            opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
            model.train()

            def step():
                losses = model.loss(model(batch["image"]), batch)
                opt.zero_grad()
                losses["loss"].backward()
                opt.step()

            step()
            t_train, _ = timed(step, repeat)
            model.eval()
            one = {"image": batch["image"][:1], "intrinsic": batch["intrinsic"][:1]}

            def infer():
                with torch.inference_mode():
                    return model.detect(model(one["image"]), one)

            infer()
            t_inf, _ = timed(infer, repeat)
            bs = cfg.train.batch_size
            print(
                f"{name:12s} {preset:5s}: {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M params, "
                f"{w}x{h} input, train {bs / t_train:.1f} images/s (batch {bs}, {t_train:.2f} s/step), "
                f"inference {1000 * t_inf:.0f} ms/image"
                f"{' (with the test-time flip)' if getattr(cfg, 'test_flip', False) else ''}, "
                f"peak RSS {peak_rss_gib():.2f} GiB"
            )


def bench_eval2d(n_samples: int) -> None:
    """eval2d vs pycocotools' COCOeval on n_samples x 6 cameras x ~50 boxes, side by side."""
    import sys

    sys.path.insert(0, str(REPO))
    from lt3d.data.frames import cameras_table
    from lt3d.eval.image.evaluate import evaluate_2d
    from lt3d.tables.gt_dir import GTDir
    from lt3d.tables.schema import TableKind
    from lt3d.tables.table import table_from_columns
    from lt3d.taxonomy import load_taxonomy
    from tests.support.coco_bridge import coco_eval

    tax = load_taxonomy("nuscenes-lt3d")
    rng = np.random.default_rng(5)
    cams = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
    tokens = np.repeat([f"s{i:05d}" for i in range(n_samples)], len(cams)).astype(object)
    names = np.tile(cams, n_samples).astype(object)
    k = np.array([[1266.0, 0, 800], [0, 1266.0, 450], [0, 0, 1]])
    cameras = cameras_table(
        list(tokens),
        list(names),
        np.tile([1600, 900], (len(tokens), 1)),
        np.tile(k, (len(tokens), 1, 1)),
        np.tile(np.eye(4), (len(tokens), 1, 1)),
        None,
        {"tool": "bench"},
    )
    freq = np.array([50.0 / (1 + i) for i in range(18)])
    per_image = 50

    def boxes(n_img, n_per, jitter=None, base=None):
        img = np.repeat(np.arange(n_img), n_per)
        if base is None:
            xy = rng.uniform(0, 1400, (len(img), 2))
            wh = rng.uniform(8, 200, (len(img), 2))
            lab = rng.choice(18, len(img), p=freq / freq.sum())
        else:
            xy, wh, lab = base
            xy = xy + rng.normal(0, jitter, xy.shape)
            lab = np.where(rng.random(len(lab)) < 0.85, lab, rng.integers(0, 18, len(lab)))
        x1y1 = np.clip(xy, 0, [1599, 899])
        x2y2 = np.clip(xy + wh, x1y1 + 1, [1600, 900])
        return img, x1y1, x2y2, lab, (xy, wh, lab)

    def table(img, x1y1, x2y2, lab, scores=None):
        cols = {
            "sample_token": tokens[img],
            "camera": names[img],
            "label": np.asarray(tax.classes, dtype=object)[lab],
            "x1": x1y1[:, 0],
            "y1": x1y1[:, 1],
            "x2": x2y2[:, 0],
            "y2": x2y2[:, 1],
        }
        if scores is not None:
            cols["score"] = scores
        return table_from_columns(cols, TableKind.BOXES2D, taxonomy=tax.name)

    n_img = len(tokens)
    g_img, g1, g2, g_lab, base = boxes(n_img, per_image // 2)
    gt2d = table(g_img, g1, g2, g_lab)
    p_img, p1, p2, p_lab, _ = boxes(n_img, per_image // 2, jitter=6.0, base=base)
    pred = table(p_img, p1, p2, p_lab, rng.random(len(p_img)).astype(np.float32))
    print(f"eval2d case: {n_samples} samples x 6 cameras, {len(gt2d)} GT and {len(pred)} predicted boxes")
    t0 = time.perf_counter()
    report = evaluate_2d(GTDir(gt=None, frames=None, cameras=cameras, gt2d=gt2d), pred, tax)
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    stats0, stats1, _, _ = coco_eval(gt2d, pred, cameras, tax.classes)
    t_ref = time.perf_counter() - t0
    same = abs(report.summary["mean_ap"] - stats0) < 1e-9 and abs(report.summary["mean_ap50"] - stats1) < 1e-9
    print(
        f"eval2d {t_ours:.1f} s vs pycocotools COCOeval {t_ref:.1f} s (evaluate+accumulate+summarize): "
        f"mAP {report.summary['mean_ap']:.6f} / {stats0:.6f}, AP50 {report.summary['mean_ap50']:.6f} / {stats1:.6f}, "
        f"equal={same}, ratio {t_ref / t_ours:.0f}x"
    )


def bench_loading(dataroot: Path | None, n: int = 20) -> None:
    """Training-sample loading of the LiDAR detectors (``tiny``, with the hierarchy): per sample,
    reading 3 sweeps, copy-paste and the model's targets, as a data-loader worker does. Baselines
    in the same run: the dense points-in-boxes test for the paste and, for PointPillars' anchor
    targets, the dense per-class IoU brute force of ``tests/test_detector_ops.py`` (checked equal).
    """
    if dataroot is None:
        print("loading: needs --dataroot (a synthetic world with annotations); skipped")
        return
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_detector_ops import _dense_anchor_assignment

    from lt3d.data.nuscenes_version import resolve_version
    from lt3d.detectors import registry
    from lt3d.detectors.contract import TrainRequest
    from lt3d.detectors.data.augment import augment_frame
    from lt3d.detectors.data.sources import NuScenesLidarSource
    from lt3d.detectors.engine import distributed
    from lt3d.detectors.engine.train import _class_stats
    from lt3d.geometry import points_in_boxes, points_in_boxes_pairs

    for name in ("centerpoint", "pointpillars"):
        plugin = registry.get(name)
        cfg = plugin.presets()["tiny"]
        source = NuScenesLidarSource(
            dataroot, resolve_version(dataroot, None), "train", cfg.train.nsweeps, "nuscenes-lt3d"
        )
        stats, _ = _class_stats(source, len(source.taxonomy.classes))
        model = plugin.build(cfg, source.taxonomy, stats)
        with tempfile.TemporaryDirectory() as tmp:
            request = TrainRequest(name, "tiny", Path(tmp), "cpu", 0, 0, False)
            dataset, _ = plugin.training_set(model, cfg, source, request, distributed.setup("cpu"))
        t_load = t_paste = t_targets = t_paste_dense = t_targets_dense = 0.0
        equal = True
        for i in range(n):
            rng = np.random.default_rng([0, 0, i])
            t0 = time.perf_counter()
            frame = source.load(i)
            t1 = time.perf_counter()
            points, boxes, labels = dataset.paste_db.paste(
                frame.points, frame.boxes, frame.labels, dataset.paste_per_class, rng
            )
            t2 = time.perf_counter()
            points, boxes = augment_frame(points, boxes, dataset.augment, rng)
            t3 = time.perf_counter()
            got = model.targets(boxes, labels)
            t4 = time.perf_counter()
            t_load, t_paste, t_targets = t_load + t1 - t0, t_paste + t2 - t1, t_targets + t4 - t3
            added = boxes[len(frame.boxes) :]
            t5 = time.perf_counter()
            inside = points_in_boxes(frame.points[:, :3], added[:, :3], added[:, 3:6], added[:, 6]).any(axis=1)
            t_paste_dense += time.perf_counter() - t5
            pairs = points_in_boxes_pairs(frame.points[:, :3], added[:, :3], added[:, 3:6], added[:, 6])[0]
            equal &= bool(np.array_equal(np.sort(pairs), np.flatnonzero(inside)))
            if name == "pointpillars" and i < 5:  # the brute force is slow: five samples
                t6 = time.perf_counter()
                tg = model.targets
                label, _ = _dense_anchor_assignment(
                    tg.anchors, tg.anchor_class, tg.pos_iou, tg.neg_iou, tg.class_coarse, boxes, labels
                )
                t_targets_dense += (time.perf_counter() - t6) * n / min(n, 5)  # per-sample mean, n samples
                equal &= bool(np.array_equal(label, got["anchor_label"]))
        ms = lambda t: 1000 * t / n  # noqa: E731
        line = (
            f"{name:12s} tiny loading, {n} train samples: read {ms(t_load):.0f} ms, paste {ms(t_paste):.0f} ms "
            f"(dense points-in-boxes alone {ms(t_paste_dense):.0f} ms), targets {ms(t_targets):.0f} ms"
        )
        if name == "pointpillars":
            line += f" (dense brute force {ms(t_targets_dense):.0f} ms, ratio {t_targets_dense / t_targets:.0f}x)"
        print(line + f", same result: {equal}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataroot", type=Path)
    parser.add_argument("--presets", default="tiny,small")
    parser.add_argument("--threads", type=int)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--sections",
        default="pillars,nms,lidar,roi,camera,eval2d",
        help="any of pillars,nms,lidar,roi,camera,eval2d,loading (loading needs --dataroot)",
    )
    parser.add_argument("--eval2d-samples", type=int, default=6019, help="the nuScenes val size")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    sections = set(args.sections.split(","))
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    if sections & {"pillars", "lidar"}:
        pts10 = frames(args.dataroot, 4, 10)
    if "pillars" in sections:
        bench_pillars(pts10[0])
    if "nms" in sections:
        bench_nms()
    if "lidar" in sections:
        bench_models(pts10, args.presets.split(","), args.repeat)
    if "roi" in sections:
        bench_roi_align()
    if "camera" in sections:
        bench_camera_models(args.presets.split(","), args.repeat)
    if "eval2d" in sections:
        bench_eval2d(args.eval2d_samples)
    if "loading" in sections:
        bench_loading(args.dataroot)


if __name__ == "__main__":
    main()

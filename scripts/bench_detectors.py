"""Detector benchmarks on CPU: pillarisation and BEV NMS against straightforward references
(checked equal, with the ratio), then training samples/s and inference ms per sample of each
LiDAR detector preset, with peak RSS.

Usage: python scripts/bench_detectors.py [--dataroot WORLD] [--presets tiny,small] [--threads N]

With ``--dataroot`` (a world written with ``--sweeps 10``, e.g. ``lt3d-fuse synth --sweeps 10``)
the frames are real 10-sweep samples of its val split; otherwise random points of the same size.
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import time
from pathlib import Path

import numpy as np
import shapely.geometry as sg
import torch


def timed(fn, repeat: int = 5) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


def loop_pillarise(points: np.ndarray, x0: float, y0: float, pillar: float, nx: int, ny: int):
    """Reference: one point at a time into a dict of cells (count and coordinate sums). The cell
    index is computed in float32, as the tensors are (float64 would move points that lie within
    rounding of a cell border)."""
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
        x, y, l, w, yaw = b
        c, s = math.cos(yaw), math.sin(yaw)
        return sg.Polygon([(x + c * dx - s * dy, y + s * dx + c * dy)
                           for dx, dy in ((l / 2, w / 2), (-l / 2, w / 2), (-l / 2, -w / 2), (l / 2, -w / 2))])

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
        return [np.column_stack([rng.uniform(-60, 60, (247_000, 2)), rng.uniform(-3, 2, 247_000),
                                 rng.uniform(0, 255, 247_000), rng.uniform(0, 0.45, 247_000)]).astype(np.float32)
                for _ in range(n)]
    from lt3d.data.nuscenes_version import resolve_version
    from lt3d.data.nuscenes import NuScenesDataset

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
    print(f"pillarisation of {len(points)} points (0.2 m, {nx}x{ny}): ours {1000 * t_ours:.1f} ms, "
          f"Python loop {1000 * t_ref:.0f} ms, equal={same}, ratio {t_ref / t_ours:.0f}x")


def bench_nms() -> None:
    from lt3d.detectors.ops.bev_iou import nms_per_class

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
    print(f"BEV NMS within classes, {n} boxes / 18 classes: ours {1000 * t_ours:.1f} ms, shapely pairwise "
          f"{1000 * t_ref:.0f} ms, equal={set(kept.tolist()) == ref}, ratio {t_ref / t_ours:.0f}x")


def bench_models(points_list: list[np.ndarray], presets: list[str], repeat: int) -> None:
    from lt3d.detectors import registry
    from lt3d.detectors.base import ClassStats
    from lt3d.detectors.data.dataset import collate, crop_points
    from lt3d.taxonomy import load_taxonomy

    tax = load_taxonomy("nuscenes-lt3d")
    rng = np.random.default_rng(2)
    stats = ClassStats(rng.uniform(0.5, 5, (18, 3)), np.full(18, -1.0), np.ones(18))
    boxes = np.column_stack([rng.uniform(-45, 45, (70, 2)), np.full(70, -1.0), rng.uniform(0.4, 5, (70, 3)),
                             rng.uniform(-3, 3, 70), rng.normal(0, 2, (70, 2))]).astype(np.float32)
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
            print(f"{name:12s} {preset:5s}: {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M params, "
                  f"{len(pts[0])} points/sample ({nsweeps} sweeps), train {bs / t_train:.1f} samples/s "
                  f"(batch {bs}, {t_train:.2f} s/step), inference {1000 * t_inf:.0f} ms/sample, "
                  f"peak RSS {peak_rss_gib():.2f} GiB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataroot", type=Path)
    parser.add_argument("--presets", default="tiny,small")
    parser.add_argument("--threads", type=int)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    pts10 = frames(args.dataroot, 4, 10)
    bench_pillars(pts10[0])
    bench_nms()
    bench_models(pts10, args.presets.split(","), args.repeat)


if __name__ == "__main__":
    main()

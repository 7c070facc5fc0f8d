"""Benchmark the dataset side: synthetic generation, GT export, sweep aggregation.

    python scripts/bench_data.py [--scenes 10] [--samples-per-scene 20] [--workers 2]
    python scripts/bench_data.py --trainval     # reader at trainval scale, whole processes

``--trainval``: ``lt3d-fuse synth --tables-only --scenes 850 --samples-per-scene 40`` (34 000
samples, no sensor files), then two whole processes side by side, wall time and peak RSS each:
ours ``lt3d-fuse gt --split val`` (load every table, export the val GT_DIR) and the devkit's
``NuScenes('v1.0-trainval')`` + ``load_gt(nusc, 'val', DetectionBox)``.

Generates the default mini-size synthetic world (10 sweeps per keyframe, 1600x900 images) in a
temporary folder, then times the GT export of all samples and the 10-sweep aggregation of each
val sample, against a baseline in the same run: loading the same tables with nuscenes-devkit's
NuScenes() plus its load_gt (when the devkit is installed).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from installed_bytecode import compile_lt3d

CHILD = """
import resource, sys, time
t0 = time.perf_counter()
{body}
print(f"{{time.perf_counter() - t0:.2f}} {{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f}}")
"""
DEVKIT_BODY = """
from nuscenes.eval.common.loaders import load_gt
from nuscenes.eval.detection.data_classes import DetectionBox
from nuscenes.nuscenes import NuScenes
nusc = NuScenes("v1.0-trainval", sys.argv[1], verbose=False)
gt = load_gt(nusc, "val", DetectionBox, verbose=False)
print(len(gt.all), "boxes", file=sys.stderr)
"""
OURS_BODY = """
from lt3d.cli import main
try:
    main(["gt", "--dataroot", sys.argv[1], "--split", "val", "-o", sys.argv[2]])
except SystemExit as exc:
    if exc.code:
        raise
"""


def whole_process(body: str, *argv: str) -> tuple[float, float, float]:
    """(wall seconds of the whole process, seconds of its body, peak RSS GiB)."""
    import subprocess
    import sys

    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CHILD.format(body=body), *argv], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-2000:])
    body_s, rss = map(float, proc.stdout.strip().splitlines()[-1].split())
    return wall, body_s, rss


def trainval(workers: int, scenes: int, existing: Path | None = None) -> None:
    import subprocess
    import sys
    from pathlib import Path

    lt3d_fuse = str(Path(sys.executable).with_name("lt3d-fuse"))
    with tempfile.TemporaryDirectory(prefix="lt3d-bench-data-") as tmp:
        world = Path(tmp) / "trainval"
        if existing is not None:
            world = existing
            print(f"world: {world} (made earlier by the same synth command)")
        else:
            t0 = time.perf_counter()
            out = subprocess.run(
                [
                    lt3d_fuse,
                    "synth",
                    "-o",
                    str(world),
                    "--scenes",
                    str(scenes),
                    "--samples-per-scene",
                    "40",
                    "--tables-only",
                    "--workers",
                    str(workers),
                ],
                capture_output=True,
                text=True,
                check=True,
            )
            print(f"{out.stdout.strip()} (whole command {time.perf_counter() - t0:.0f} s)", flush=True)
        sizes = {p.name: p.stat().st_size / 2**20 for p in (world / "v1.0-trainval").glob("*.json")}
        print(
            "largest tables: "
            + ", ".join(f"{k} {v:.0f} MiB" for k, v in sorted(sizes.items(), key=lambda kv: -kv[1])[:3])
        )
        ours = whole_process(OURS_BODY, str(world), str(Path(tmp) / "gt_val"))
        print(
            f"ours `lt3d-fuse gt --split val`: {ours[0]:.1f} s whole process ({ours[1]:.1f} s after start-up), "
            f"peak RSS {ours[2]:.2f} GiB",
            flush=True,
        )
        dev = whole_process(DEVKIT_BODY, str(world))
        print(
            f"devkit NuScenes('v1.0-trainval') + load_gt('val'): {dev[0]:.1f} s whole process, "
            f"peak RSS {dev[2]:.2f} GiB"
        )
        print(f"ours / devkit: time {ours[0] / dev[0]:.2f}, peak memory {ours[2] / dev[2]:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--samples-per-scene", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--trainval", action="store_true", help="the reader at trainval scale (see above)")
    parser.add_argument("--trainval-scenes", type=int, default=850, help="scenes of the --trainval world")
    parser.add_argument("--world", type=Path, help="--trainval on this tables-only world instead of a new one")
    args = parser.parse_args()
    print(compile_lt3d(), flush=True)
    if args.trainval:
        trainval(args.workers, args.trainval_scenes, args.world)
        return

    from lt3d.data.nuscenes import NuScenesDataset
    from lt3d.data.synth import SynthConfig, generate

    with tempfile.TemporaryDirectory() as root:
        cfg = SynthConfig(scenes=args.scenes, samples_per_scene=args.samples_per_scene, workers=args.workers)
        t0 = time.perf_counter()
        summary = generate(root, cfg)
        t_gen = time.perf_counter() - t0
        print(
            f"synthetic generation: {summary['samples']} samples ({summary['scenes']} scenes, {cfg.sweeps} sweeps, "
            f"6 cameras 1600x900) in {t_gen:.1f} s with {args.workers} workers = "
            f"{summary['samples'] / t_gen:.1f} samples/s"
        )
        t0 = time.perf_counter()
        ds = NuScenesDataset(root, cfg.version)
        samples = ds.split_samples("all")
        tables = ds.gt_tables(samples, "nuscenes-lt3d")
        t_gt = time.perf_counter() - t0
        print(
            f"GT export (load tables + GT/frames/cameras of all samples): {len(samples)} samples, "
            f"{len(tables.gt)} boxes in {t_gt:.2f} s = {len(samples) / t_gt:.0f} samples/s"
        )
        val = ds.split_samples("val")
        t0 = time.perf_counter()
        n_points = sum(len(ds.lidar_points(s, 10)) for s in val)
        t_sweeps = time.perf_counter() - t0
        print(
            f"10-sweep aggregation: {1000 * t_sweeps / len(val):.1f} ms per sample "
            f"({n_points / len(val):.0f} points per sample, {len(val)} val samples)"
        )
        try:
            from nuscenes.eval.common.loaders import load_gt
            from nuscenes.eval.detection.data_classes import DetectionBox
            from nuscenes.nuscenes import NuScenes
        except ImportError:
            print("nuscenes-devkit not installed: no baseline")
            return
        t0 = time.perf_counter()
        nusc = NuScenes(cfg.version, root, verbose=False)
        split = "mini_val" if cfg.version.endswith("mini") else "val"
        gt = load_gt(nusc, split, DetectionBox, verbose=False)
        t_dev = time.perf_counter() - t0
        t0 = time.perf_counter()
        ours = NuScenesDataset(root, cfg.version)
        ours.gt_tables(ours.split_samples(split), "nuscenes")
        t_ours = time.perf_counter() - t0
        print(
            f"baseline: devkit NuScenes() + load_gt('{split}'): {t_dev:.2f} s; ours (same split): {t_ours:.2f} s "
            f"-> {t_dev / t_ours:.1f}x ({len(gt.all)} boxes)"
        )


if __name__ == "__main__":
    main()

"""Benchmark the dataset side: synthetic generation, GT export, sweep aggregation.

    python scripts/bench_data.py [--scenes 10] [--samples-per-scene 20] [--workers 2]

Generates the default mini-size synthetic world (10 sweeps per keyframe, 1600x900 images) in a
temporary folder, then times the GT export of all samples and the 10-sweep aggregation of each
val sample, against a baseline in the same run: loading the same tables with nuscenes-devkit's
NuScenes() plus its load_gt (when the devkit is installed).
"""

from __future__ import annotations

import argparse
import tempfile
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--samples-per-scene", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    from lt3d.data.nuscenes import NuScenesDataset
    from lt3d.data.synth import SynthConfig, generate

    with tempfile.TemporaryDirectory() as root:
        cfg = SynthConfig(scenes=args.scenes, samples_per_scene=args.samples_per_scene, workers=args.workers)
        t0 = time.perf_counter()
        summary = generate(root, cfg)
        t_gen = time.perf_counter() - t0
        print(f"synthetic generation: {summary['samples']} samples ({summary['scenes']} scenes, {cfg.sweeps} sweeps, "
              f"6 cameras 1600x900) in {t_gen:.1f} s with {args.workers} workers = {summary['samples'] / t_gen:.1f} samples/s")
        t0 = time.perf_counter()
        ds = NuScenesDataset(root, cfg.version)
        samples = ds.split_samples("all")
        tables = ds.gt_tables(samples, "nuscenes-lt3d")
        t_gt = time.perf_counter() - t0
        print(f"GT export (load tables + GT/frames/cameras of all samples): {len(samples)} samples, "
              f"{len(tables['gt'])} boxes in {t_gt:.2f} s = {len(samples) / t_gt:.0f} samples/s")
        val = ds.split_samples("val")
        t0 = time.perf_counter()
        n_points = sum(len(ds.lidar_points(s, 10)) for s in val)
        t_sweeps = time.perf_counter() - t0
        print(f"10-sweep aggregation: {1000 * t_sweeps / len(val):.1f} ms per sample "
              f"({n_points / len(val):.0f} points per sample, {len(val)} val samples)")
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
        print(f"baseline: devkit NuScenes() + load_gt('{split}'): {t_dev:.2f} s; ours (same split): {t_ours:.2f} s "
              f"-> {t_dev / t_ours:.1f}x ({len(gt.all)} boxes)")


if __name__ == "__main__":
    main()

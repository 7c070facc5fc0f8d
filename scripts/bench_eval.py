"""Benchmark the evaluator on a generated nuScenes-val-scale case, against nuscenes-devkit.

    python scripts/bench_eval.py [--samples 6019] [--devkit-samples 300]

Every time is the median of ``--repeats`` runs (default 3). Prints: case size; our full nuscenes-lt3d report time (4 thresholds x 3 LCA levels, TP errors,
confusion, no plots) and peak RSS; our `nuscenes` metric time; the devkit's DetectionEval.evaluate
time on the first N samples (the devkit is too slow for the full case) scaled linearly by the
prediction count (its matching cost is linear in predictions for a fixed GT density); the ratio.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def median_time(fn, repeats: int):
    """(median seconds over ``repeats`` calls, last result): this shared machine is noisy."""
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def subset(case, n):
    from dataclasses import replace

    tokens = set(case.frames.col("sample_token")[:n])
    keep = lambda t: np.isin(t.col("sample_token").astype(str), list(tokens))  # noqa: E731
    return replace(case, gt=replace(case.gt.filter(keep(case.gt)), samples=tuple(sorted(tokens))),
                   pred=replace(case.pred.filter(keep(case.pred)), samples=tuple(case.frames.col("sample_token")[:n])),
                   frames=case.frames.filter(keep(case.frames)), bike_racks=case.bike_racks.filter(keep(case.bike_racks)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=6019)
    parser.add_argument("--gt-per-sample", type=float, default=30)
    parser.add_argument("--preds-per-sample", type=int, default=500)
    parser.add_argument("--devkit-samples", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per measurement (median)")
    args = parser.parse_args()

    from lt3d.eval import evaluate, load_config
    from lt3d.sim.cases import make_case

    # Warm the numba cache so compile time is not timed (first import compiles once per install).
    warm = make_case(n_samples=5, seed=99)
    evaluate(warm.gt, warm.pred, "nuscenes-lt3d", frames=warm.frames)

    t0 = time.perf_counter()
    case = make_case(n_samples=args.samples, gt_per_sample=args.gt_per_sample, preds_per_sample=args.preds_per_sample,
                     taxonomy="nuscenes-lt3d", seed=0, tie_fraction=0.05)
    print(f"case: {args.samples} samples, {len(case.gt)} GT, {len(case.pred)} predictions, 18 classes "
          f"(generated in {time.perf_counter() - t0:.1f} s)")
    rss_before = rss_gib()
    t_lt3d, report = median_time(
        lambda: evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, bike_racks=case.bike_racks),
        args.repeats)
    print(f"ours nuscenes-lt3d full report: {t_lt3d:.2f} s, mAP {report.mean_ap:.4f}, "
          f"peak RSS {rss_gib():.2f} GiB (before: {rss_before:.2f} GiB)")

    nus = make_case(n_samples=args.samples, gt_per_sample=args.gt_per_sample, preds_per_sample=args.preds_per_sample,
                    taxonomy="nuscenes", seed=1, tie_fraction=0.05)
    cfg = load_config("nuscenes")
    t_ours, full = median_time(lambda: evaluate(nus.gt, nus.pred, cfg, frames=nus.frames, bike_racks=nus.bike_racks),
                               args.repeats)
    print(f"ours nuscenes metric, full case: {t_ours:.2f} s, mAP {full.mean_ap:.4f}, NDS {full.nd_score:.4f}")
    try:
        from devkit_bridge import run_devkit
    except ImportError as exc:
        print(f"devkit comparison skipped: {exc}")
        return
    small = subset(nus, args.devkit_samples)
    t_ours_small, ours_small = median_time(
        lambda: evaluate(small.gt, small.pred, cfg, frames=small.frames, bike_racks=small.bike_racks), args.repeats)
    t_dev_small, (theirs, _) = median_time(
        lambda: run_devkit(small.gt, small.pred, small.frames, small.bike_racks, cfg), args.repeats)
    scale = len(nus.pred) / len(small.pred)
    t_dev = t_dev_small * scale
    print(f"subset of {args.devkit_samples} samples ({len(small.pred)} predictions): ours {t_ours_small:.2f} s, "
          f"devkit {t_dev_small:.2f} s (same mAP: {abs(ours_small.mean_ap - theirs['mean_ap']) < 1e-9})")
    print(f"devkit scaled to the full case (x{scale:.1f} predictions): {t_dev:.0f} s")
    print(f"ratio devkit / ours, nuscenes metric on the full case: {t_dev / t_ours:.0f}x")


if __name__ == "__main__":
    main()

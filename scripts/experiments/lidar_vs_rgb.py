"""The LT3D observation on two evaluations: the RGB detector's within-superclass confusion is
cleaner than the LiDAR detector's, while its localisation error (ATE) is larger.

Reads the ``metrics_summary.json`` that ``lt3d-fuse eval --protocol nuscenes-lt3d`` writes for each
detector and prints, per superclass, the share of matched predictions whose GT has the predicted
class (the confusion matrix's diagonal weighted by the matched counts: 1 = no within-superclass
confusion) and the mean ATE over the superclass's classes with a finite ATE.

Usage: python scripts/experiments/lidar_vs_rgb.py --lidar EVAL_DIR --rgb EVAL_DIR
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def diagonal_share(block: dict) -> tuple[float, int]:
    matched = block["matched"]
    hits = sum(row[i] * n for i, (row, n) in enumerate(zip(block["matrix"], matched)) if n and not math.isnan(row[i]))
    total = sum(matched)
    return (hits / total if total else float("nan")), total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lidar", type=Path, required=True)
    parser.add_argument("--rgb", type=Path, required=True)
    args = parser.parse_args()
    runs = {
        name: json.loads((path / "metrics_summary.json").read_text())
        for name, path in (("LiDAR", args.lidar), ("RGB", args.rgb))
    }
    print(f"{'superclass':12s} {'detector':6s} {'own-class share':>16s} {'matched':>8s} {'mean ATE (m)':>13s}")
    for coarse, block in runs["LiDAR"]["lt3d"]["confusion"].items():
        for name, summary in runs.items():
            share, total = diagonal_share(summary["lt3d"]["confusion"][coarse])
            ates = [summary["label_tp_errors"][c]["trans_err"] for c in block["classes"]]
            ates = [a for a in ates if a is not None and math.isfinite(a)]
            mean_ate = sum(ates) / len(ates) if ates else float("nan")
            print(f"{coarse:12s} {name:6s} {share:16.3f} {total:8d} {mean_ate:13.3f}")


if __name__ == "__main__":
    main()

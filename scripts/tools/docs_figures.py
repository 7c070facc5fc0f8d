"""Regenerate the figures the docs show (docs/img/), from simulated tables: nothing to download.

    python scripts/tools/docs_figures.py [--loss-from RUN_DIR]

Writes docs/img/ap_by_class.png, confusion_pedestrian.png and sweep_map.png from
``lt3d.example_tables(n_samples=30, seed=0)`` (filter + rescore, then the evaluator's summary
set and a radius sweep), and with --loss-from the loss curve of a training run's metrics.csv.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import lt3d

OUT = Path(__file__).resolve().parents[2] / "docs" / "img"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loss-from", type=Path, help="a training run folder (its metrics.csv)")
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    ex = lt3d.example_tables(n_samples=30, seed=0)
    pipeline = lt3d.Filter.from_preset("nuscenes-lt3d", radius_m=4.0) | lt3d.Rescore()
    fused = pipeline(ex.lidar, lt3d.Evidence(rgb=ex.rgb, boxes2d=ex.boxes2d, cameras=ex.cameras)).table
    report = lt3d.evaluate(
        ex.gt, fused, "nuscenes-lt3d", frames=ex.frames, bike_racks=ex.bike_racks, ranges_m=(0, 20, 30, 40, 50)
    )
    with tempfile.TemporaryDirectory() as tmp:
        for path in report.plot(tmp):
            if path.name in ("ap_by_class.png", "confusion_pedestrian.png"):
                shutil.copy(path, OUT / path.name)
    sweep = lt3d.sweep_radii(
        ex.lidar,
        ex.rgb,
        ex.gt,
        ex.frames,
        "nuscenes-lt3d",
        [0.5, 1, 2, 4, 8, 16],
        workers=1,
        title="simulated LiDAR filtered by simulated RGB, 30 samples",
    )
    sweep.plot(OUT / "sweep_map.png")
    if args.loss_from is not None:
        from lt3d.detectors.engine.train import _loss_curve

        _loss_curve(args.loss_from / "metrics.csv", OUT / "loss_curve.png")
    print(f"wrote the figures to {OUT}")


if __name__ == "__main__":
    main()

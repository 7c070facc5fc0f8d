"""Make the bundled ``synth-tiny`` checkpoints (package data under ``lt3d/detectors/weights``).

Recipe (this script runs it; the defaults reproduce the shipped files):

    lt3d-fuse synth -o WORLD --scenes 40 --seed 0 --sweeps 10 --image-scale 0.25
    lt3d-fuse train centerpoint  --dataroot WORLD --split train --preset tiny --seed 0 -o RUNS/centerpoint
    lt3d-fuse train pointpillars --dataroot WORLD --split train --preset tiny --seed 0 -o RUNS/pointpillars
    lt3d-fuse train fcos3d       --dataroot WORLD --split train --preset tiny --seed 0 -o RUNS/fcos3d
    lt3d-fuse train centernet2   --dataroot WORLD --split train --preset tiny --seed 0 -o RUNS/centernet2

then each run's ``last.pt`` is reduced to what detection needs (config, taxonomy, class
statistics, the weights in float16, the recipe) and written atomically as
``<detector>-synth-tiny.pt``. Training is deterministic on CPU given the seed and the world, so a
rerun reproduces the weights up to floating-point summation order across thread counts.

Usage: python scripts/train_bundled.py [--world DIR] [--runs DIR] [--detectors centerpoint,pointpillars,fcos3d,centernet2]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import torch

from lt3d.detectors.engine.checkpoint import bundled_path, save_checkpoint

WORLD_ARGS = ["--scenes", "40", "--seed", "0", "--sweeps", "10", "--image-scale", "0.25"]
KEEP = ("format", "detector", "preset", "config", "taxonomy", "class_stats", "sweeps_used", "seed", "train_samples")


def lt3d(*args: str) -> None:
    cmd = [sys.executable, "-m", "lt3d", *args]
    print("$", " ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True)


def bundle(last: Path, out: Path, recipe: list[str]) -> None:
    ck = torch.load(last, map_location="cpu", weights_only=True)
    slim = {k: ck[k] for k in KEEP}
    slim["model"] = {k: v.half() if v.is_floating_point() else v for k, v in ck["model"].items()}
    slim["recipe"] = recipe
    save_checkpoint(slim, out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", type=Path, default=Path("out/bundled/world"))
    parser.add_argument("--runs", type=Path, default=Path("out/bundled/runs"))
    parser.add_argument("--detectors", default="centerpoint,pointpillars,fcos3d,centernet2")
    args = parser.parse_args()
    if not (args.world / "v1.0-trainval").is_dir():
        lt3d("synth", "-o", str(args.world), *WORLD_ARGS)
    for det in args.detectors.split(","):
        run = args.runs / det
        train_args = ["train", det, "--dataroot", str(args.world), "--split", "train", "--preset", "tiny",
                      "--seed", "0", "-o", str(run)]
        start = time.time()
        if not (run / "last.pt").is_file():
            lt3d(*train_args)
        print(f"{det}: trained in {time.time() - start:.0f} s")
        recipe = [" ".join(["lt3d-fuse synth -o WORLD", *WORLD_ARGS]), " ".join(["lt3d-fuse", *train_args])]
        bundle(run / "last.pt", bundled_path(det, "synth-tiny"), recipe)


if __name__ == "__main__":
    main()

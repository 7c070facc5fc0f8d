"""Make the bundled ``synth-tiny`` checkpoints (package data under ``lt3d/detectors/weights``).

Recipe (this script runs it; the defaults reproduce the shipped files):

    lt3d-fuse synth -o WORLD --splits 32,8,8 --seed 0 --sweeps 10 --image-scale 0.25
    lt3d-fuse train centerpoint  --dataroot WORLD --split train --preset tiny --seed 0 -o RUNS/centerpoint
    lt3d-fuse train pointpillars --dataroot WORLD --split train --preset tiny --seed 0 -o RUNS/pointpillars
    lt3d-fuse train fcos3d       --dataroot WORLD --split train --preset tiny --seed 0 -o RUNS/fcos3d
    lt3d-fuse train centernet2   --dataroot WORLD --split train --preset tiny --seed 0 -o RUNS/centernet2

then each run's ``last.pt`` is reduced to what detection needs (config, taxonomy, class
statistics, the weights in float16, the recipe) and written atomically as
``<detector>-synth-tiny.pt``. Training is deterministic on CPU given the seed, the world and the
thread count (stored in the checkpoint), so a rerun at the same thread count reproduces the weights.

The weights see only the world's 32 train scenes; the val and test scenes (and those of any other
world of seed 0: scene content follows the scene name) are held out, which the evaluator's
training-overlap guard checks from the provenance ``detect`` writes.

A run folder that already holds a finished ``last.pt`` is reused only when its recipe
(``recipe.json``: the world and train commands), its config (today's preset), seed and training
samples all match; anything else (a stale run of an older recipe or preset) is trained afresh.

Usage: python scripts/tools/train_bundled.py [--world DIR] [--runs DIR]
           [--detectors centerpoint,pointpillars,fcos3d,centernet2]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch

from lt3d.detectors.engine.checkpoint import bundled_path, save_checkpoint

WORLD_ARGS = ["--splits", "32,8,8", "--seed", "0", "--sweeps", "10", "--image-scale", "0.25"]
KEEP = (
    "format",
    "detector",
    "preset",
    "config",
    "taxonomy",
    "class_stats",
    "sweeps_used",
    "seed",
    "train_samples",
    "threads",
)


def lt3d(*args: str) -> None:
    cmd = [sys.executable, "-m", "lt3d", *args]
    print("$", " ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True)


def bundle(last: Path, out: Path, recipe: list[str]) -> None:
    ck = torch.load(last, map_location="cpu", weights_only=True)
    slim = {k: ck[k] for k in KEEP if k in ck}
    slim["model"] = {k: v.half() if v.is_floating_point() else v for k, v in ck["model"].items()}
    slim["recipe"] = recipe
    save_checkpoint(slim, out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")


def reusable(run: Path, detector: str, recipe: list[str], world: Path) -> bool:
    """Whether ``run`` holds a finished training of exactly this recipe and today's preset."""
    from lt3d.data.nuscenes import NuScenesDataset
    from lt3d.detectors import registry
    from lt3d.detectors.config import to_dict
    from lt3d.detectors.engine.train import _stored_config

    last, stored_recipe = run / "last.pt", run / "recipe.json"
    if not (last.is_file() and stored_recipe.is_file()) or json.loads(stored_recipe.read_text()) != recipe:
        return False
    ck = torch.load(last, map_location="cpu", weights_only=True)
    preset = registry.get(detector).presets()["tiny"]
    train_samples = NuScenesDataset(world, "v1.0-trainval").split_samples("train")
    return (
        _stored_config(type(preset), ck.get("config")) == to_dict(preset)
        and ck.get("seed") == 0
        and list(ck.get("train_samples") or []) == train_samples
        and ck.get("epoch") == preset.train.epochs
    )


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
        train_args = [
            "train",
            det,
            "--dataroot",
            str(args.world),
            "--split",
            "train",
            "--preset",
            "tiny",
            "--seed",
            "0",
            "-o",
            str(run),
        ]
        start = time.time()
        # The recipe names the world and the run folder by role, not by this machine's paths.
        shown = ["WORLD" if a == str(args.world) else f"RUNS/{det}" if a == str(run) else a for a in train_args]
        recipe = [" ".join(["lt3d-fuse synth -o WORLD", *WORLD_ARGS]), " ".join(["lt3d-fuse", *shown])]
        if reusable(run, det, recipe, args.world):
            print(f"{det}: reusing {run / 'last.pt'} (same recipe, preset, seed and training samples)")
        else:
            if run.exists():
                print(f"{det}: {run} holds another or unfinished run; training afresh")
                shutil.rmtree(run)
            lt3d(*train_args)
            (run / "recipe.json").write_text(json.dumps(recipe))
            print(f"{det}: trained in {time.time() - start:.0f} s")
        bundle(run / "last.pt", bundled_path(det, "synth-tiny"), recipe)


if __name__ == "__main__":
    main()

"""What a CenterPoint checkpoint's velocity head answers at the GT centres of a split's frames.

    python scripts/experiments/velocity_diag.py --world WORLD --checkpoint synth-tiny --split train --frames 12

Prints, per split: how many GT objects move (> 1 m/s), their median speed, the median predicted
speed at the centres of moving and of static objects, and the median velocity error of each.
The head is read where the training loss reads it (the box-code map at each GT centre cell), so a
head that predicts ~0 everywhere shows as equal medians for moving and static objects.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from lt3d.detectors.centerpoint import box_code_at_targets
from lt3d.detectors.data.dataset import TrainingSet, collate
from lt3d.detectors.data.sources import NuScenesLidarSource
from lt3d.detectors.engine.checkpoint import build_model, load_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", required=True)
    parser.add_argument("--version", default="v1.0-trainval")
    parser.add_argument("--checkpoint", default="synth-tiny")
    parser.add_argument("--split", action="append", help="repeatable; default train and test")
    parser.add_argument("--frames", type=int, default=12, help="frames per split, evenly spaced")
    args = parser.parse_args()
    torch.set_num_threads(2)
    model = build_model(load_checkpoint("centerpoint", args.checkpoint))
    for split in args.split or ["train", "test"]:
        src = NuScenesLidarSource(args.world, args.version, split, model.cfg.train.nsweeps)
        src.sample_tokens = src.sample_tokens[:: max(1, len(src.sample_tokens) // args.frames)][: args.frames]
        data = TrainingSet(src, model.targets, model.grid, None, None, None, seed=0)
        batch = collate([data[i] for i in range(len(src))])
        with torch.no_grad():
            out = model(batch["points"], batch["batch_index"], batch["batch_size"])
        pred = box_code_at_targets(out, batch).numpy()[..., 8:10]
        target = batch["code"].numpy()[..., 8:10]
        known = batch["code_weight"].numpy()[..., 8] > 0
        speed = np.hypot(target[..., 0], target[..., 1])
        moving, static = known & (speed > 1.0), known & (speed <= 1.0)
        predicted = np.hypot(pred[..., 0], pred[..., 1])
        error = np.hypot(*(pred - target).transpose(2, 0, 1))
        print(
            f"{split}: {len(src)} frames, {known.sum()} objects, {moving.sum()} moving "
            f"({moving.sum() / max(known.sum(), 1):.0%}; median {np.median(speed[moving]):.2f} m/s); predicted speed "
            f"median {np.median(predicted[moving]):.3f} m/s at moving, {np.median(predicted[static]):.3f} at static; "
            f"velocity error median {np.median(error[moving]):.2f} m/s moving, {np.median(error[static]):.2f} static"
        )


if __name__ == "__main__":
    main()

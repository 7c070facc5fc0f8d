"""Is the motion cue in a CenterPoint checkpoint's features? A linear probe at the GT centres.

    python scripts/experiments/velocity_probe.py --world WORLD --checkpoint RUN/last.pt [--frames 60]

Reads the head's shared features (what the velocity branch, a 1x1 conv, sees) at the GT centre
cells of ``--frames`` evenly spaced train frames, fits a linear map to the GT velocity by least
squares on 70 % of the objects and by L1 (iteratively reweighted) for comparison, and prints on
the other 30 %: the sign accuracy of vy for moving objects (> 1 m/s), their median error, and the
mean error over all objects against predicting zero (what the trained head does).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from lt3d.detectors.data.dataset import TrainingSet, collate
from lt3d.detectors.data.sources import NuScenesLidarSource
from lt3d.detectors.engine.checkpoint import build_model, load_checkpoint


def centre_features(model, source, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, C) shared-head features and (N, 2) GT velocities at the known-velocity GT centres."""
    tokens = source.sample_tokens
    chosen = tokens[:: max(1, len(tokens) // frames)][:frames]
    feats, velocity = [], []
    for lo in range(0, len(chosen), 4):
        source.sample_tokens = chosen[lo : lo + 4]
        data = TrainingSet(source, model.targets, model.grid, None, None, None, seed=0)
        batch = collate([data[i] for i in range(len(source.sample_tokens))])
        with torch.no_grad():
            x = model.head.tasks[0].shared(model.encoder(batch["points"], batch["batch_index"], batch["batch_size"]))
        flat = x.flatten(2)
        known = batch["code_weight"][..., 8] > 0
        for i in range(len(flat)):
            feats.append(flat[i][:, batch["ind"][i][known[i]]].T.numpy())
            velocity.append(batch["code"][i][known[i]][:, 8:10].numpy())
    source.sample_tokens = tokens
    return np.concatenate(feats), np.concatenate(velocity)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", required=True)
    parser.add_argument("--version", default="v1.0-trainval")
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--frames", type=int, default=60)
    args = parser.parse_args()
    torch.set_num_threads(2)
    model = build_model(load_checkpoint("centerpoint", args.checkpoint)).eval()
    source = NuScenesLidarSource(args.world, args.version, "train", model.cfg.train.nsweeps)
    x, y = centre_features(model, source, args.frames)
    n = len(x)
    fit = np.arange(n) < int(0.7 * n)
    xa = np.column_stack([x, np.ones(n)])
    w_l2, *_ = np.linalg.lstsq(xa[fit], y[fit], rcond=None)
    w_l1 = w_l2.copy()
    for _ in range(50):  # IRLS for the L1 (sum of Euclidean errors) fit
        weight = 1 / np.sqrt(np.linalg.norm(xa[fit] @ w_l1 - y[fit], axis=1) + 1e-3)
        w_l1, *_ = np.linalg.lstsq(xa[fit] * weight[:, None], y[fit] * weight[:, None], rcond=None)
    held, truth = xa[~fit], y[~fit]
    moving = np.linalg.norm(truth, axis=1) > 1.0
    zero = np.linalg.norm(truth, axis=1)
    print(f"{n} objects at GT centres ({moving.mean():.0%} of the held-out ones moving)")
    for name, w in (("least squares", w_l2), ("L1", w_l1)):
        pred = held @ w
        err = np.linalg.norm(pred - truth, axis=1)
        sign = np.mean(np.sign(pred[moving, 1]) == np.sign(truth[moving, 1]))
        print(
            f"{name} probe: sign(vy) right for {sign:.0%} of moving objects; "
            f"median error moving {np.median(err[moving]):.2f} "
            f"m/s (zero: {np.median(zero[moving]):.2f}); mean error all {err.mean():.2f} m/s (zero: {zero.mean():.2f})"
        )


if __name__ == "__main__":
    main()

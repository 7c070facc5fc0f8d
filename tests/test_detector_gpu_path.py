"""The GPU path's code, exercised on CPU: mixed precision (bf16 autocast here, fp16 +
GradScaler on CUDA) and the device-agnostic 2D NMS. scripts/gpu_check.sh runs the CUDA side.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers import FAST


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _greedy_reference(boxes, scores, labels, threshold) -> list[int]:
    """The textbook greedy NMS, per label, in plain Python (its own IoU)."""
    order = sorted(range(len(boxes)), key=lambda i: (-scores[i], i))
    keep: list[int] = []
    for i in order:
        if all(labels[j] != labels[i] or _iou(boxes[i], boxes[j]) <= threshold for j in keep):
            keep.append(i)
    return keep


@pytest.mark.parametrize("seed", range(5))
def test_nms_2d_equals_the_textbook_greedy_loop(seed):
    from lt3d.detectors.ops.boxes2d import nms_2d

    rng = np.random.default_rng(seed)
    n = 120
    xy = rng.uniform(0, 200, (n, 2))
    wh = rng.uniform(5, 60, (n, 2))
    boxes = np.concatenate([xy, xy + wh], axis=1)
    scores = np.round(rng.random(n), 2)  # ties included
    labels = rng.integers(0, 3, n)
    got = nms_2d(torch.tensor(boxes), torch.tensor(scores), torch.tensor(labels), 0.4).tolist()
    assert got == _greedy_reference(boxes.tolist(), scores.tolist(), labels.tolist(), 0.4)


def test_amp_uses_bf16_on_cpu_and_fp16_on_cuda():
    from lt3d.detectors.engine.device import amp_dtype_for

    assert amp_dtype_for(torch.device("cpu")) is torch.bfloat16
    assert amp_dtype_for(torch.device("cuda")) is torch.float16


@pytest.mark.slow  # the default tier stays under 3 minutes; CI's long tier runs it
def test_bf16_autocast_forward_stays_close_to_float32(world):
    """The CenterPoint tiny forward under CPU bf16 autocast agrees with float32 to bf16 precision."""
    from lt3d.detectors.centerpoint import CenterPoint, centerpoint_presets
    from lt3d.detectors.data.dataset import TrainingSet, collate
    from lt3d.detectors.data.sources import NuScenesLidarSource

    torch.manual_seed(0)
    cfg = centerpoint_presets()["tiny"]
    source = NuScenesLidarSource(world, "v1.0-mini", "train", 3)
    model = CenterPoint(cfg, source.taxonomy).eval()
    data = TrainingSet(source, model.targets, model.grid, None, None, None, seed=0)
    batch = collate([data[0]])
    with torch.no_grad():
        full = model(batch["points"], batch["batch_index"], batch["batch_size"])
        with torch.autocast("cpu", dtype=torch.bfloat16):
            half = model(batch["points"], batch["batch_index"], batch["batch_size"])
    for key in ("heatmap", "box"):
        a, b = full[key].float(), half[key].float()
        assert half[key].dtype is torch.bfloat16 or half[key].dtype is torch.float32
        rel = float((a - b).abs().max() / a.abs().max().clamp(min=1e-6))
        assert rel < 0.05, (key, rel)


@pytest.mark.slow
@pytest.mark.parametrize("detector", ["centerpoint", "centernet2"])
def test_training_with_amp_on_cpu(detector, world, run_cli, tmp_path):
    import csv

    code, _, err = run_cli("train", detector, "--dataroot", world, "-o", tmp_path / "r", *FAST, "--epochs", 1, "--amp")
    assert code == 0, err
    losses = [float(r["loss"]) for r in csv.DictReader((tmp_path / "r" / "metrics.csv").open())]
    assert losses and all(math.isfinite(v) for v in losses)

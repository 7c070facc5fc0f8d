"""``lt3d-fuse detect`` as a user runs it, amortised over a split, and where its time goes.

    python scripts/bench_detect.py --world WORLD [--split val] [--detectors centerpoint,fcos3d,centernet2]

For each detector (its bundled ``synth-tiny`` checkpoint, defaults as typed): the whole command in
a fresh process (start-up, checkpoint, data loading, forward, decode, writing the table) as ms per
sample (LiDAR) or per image (camera), and the same work in-process split into its parts — reading
the inputs (points / decoded images), the model's forward, its decode + NMS, and assembling the
table — so that the floor under the whole command is visible. The start-up of a bare
``python -c "import torch"`` is printed beside it (what no detector can go below).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from installed_bytecode import compile_lt3d


def whole_command(detector: str, world: Path, split: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "lt3d",
                "detect",
                detector,
                "--checkpoint",
                "synth-tiny",
                "--dataroot",
                str(world),
                "--split",
                split,
                "-o",
                str(Path(tmp) / "out.parquet"),
            ],
            check=True,
            capture_output=True,
        )
        return time.perf_counter() - start


def parts(detector: str, world: Path, split: str) -> tuple[int, dict[str, float]]:
    """(items, {part: seconds}) of detection done step by step in this process."""
    import torch

    from lt3d.data.datasets import DatasetSplit
    from lt3d.detectors.engine.checkpoint import build_model, load_checkpoint

    ck = load_checkpoint(detector, "synth-tiny")
    plugin = ck.plugin
    source = plugin.open_source(ck.config, DatasetSplit(dataroot=world, split=split), with_gt=False)
    model = build_model(ck).eval()
    times = dict.fromkeys(("read inputs", "forward", "decode + NMS"), 0.0)
    batch_size = 4 if plugin.modality == "lidar" else 8
    if plugin.modality == "lidar":
        from lt3d.detectors.data.dataset import InferenceSet
        from lt3d.detectors.data.dataset import collate as collate_fn

        items = InferenceSet(source, model.grid, list(range(len(source))))
    else:
        from lt3d.detectors.data.image_dataset import ImageInferenceSet
        from lt3d.detectors.data.image_dataset import collate_images as collate_fn

        items = ImageInferenceSet(source, list(range(len(source))))
    with torch.inference_mode():
        for lo in range(0, len(items), batch_size):
            t0 = time.perf_counter()
            batch = collate_fn([items[i] for i in range(lo, min(lo + batch_size, len(items)))])
            t1 = time.perf_counter()
            raw = model(*plugin.model_inputs(batch))
            t2 = time.perf_counter()
            model.detect(raw) if plugin.modality == "lidar" else model.detect(raw, batch)
            t3 = time.perf_counter()
            times["read inputs"] += t1 - t0
            times["forward"] += t2 - t1
            times["decode + NMS"] += t3 - t2
    return len(items), times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--detectors", default="centerpoint,fcos3d,centernet2")
    args = parser.parse_args()
    print(compile_lt3d(), flush=True)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import torch"], check=True)
    torch_start = time.perf_counter() - start
    print(f"python -c 'import torch': {torch_start:.2f} s (no detect command can start faster)")
    from lt3d.detectors import registry

    for det in args.detectors.split(","):
        n, split_times = parts(det, args.world, args.split)
        wall = whole_command(det, args.world, args.split)
        unit = registry.get(det).unit
        inside = sum(split_times.values())
        print(
            f"{det}: whole command {wall:.1f} s for {n} {unit}s = {1000 * wall / n:.0f} ms/{unit}; in-process "
            + ", ".join(f"{k} {1000 * v / n:.0f}" for k, v in split_times.items())
            + f" ms/{unit} (sum {1000 * inside / n:.0f}; start-up, checkpoint, table and writing "
            f"{1000 * (wall - inside) / n:.0f} ms/{unit} amortised)"
        )


if __name__ == "__main__":
    main()

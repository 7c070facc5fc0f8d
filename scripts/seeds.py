"""Train and evaluate one detector preset over several seeds; report mean +- sd per group on test.

The held-out protocol: each seed trains on the world's ``train`` split and is scored on ``test``
(nothing is chosen on test). 3D detectors are scored with ``eval`` (LT3D mAP at LCA 0 per
Many/Medium/Few/All, NDS and its TP errors), CenterNet2-lite with ``eval2d`` (AP@0.5 per group).
Each run records the intra-op thread count it used (results are bit-reproducible per seed only
at the same count).

Usage:
    python scripts/seeds.py --world WORLD --detector centerpoint --preset tiny --seeds 0,1,2 --out runs/seeds

Writes ``OUT/<detector>-<preset>/seeds.csv`` (one row per seed) and ``seeds.md`` (mean +- sd),
anew after each seed.
A seed whose run folder already holds a finished evaluation is not retrained; a training cut
before its last epoch (a session's end) is resumed from its checkpoint.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from lt3d.files import write_text

GROUPS = ("Many", "Medium", "Few", "All")
TP_ERRORS = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")


def lt3d(*args: str) -> None:
    cmd = [sys.executable, "-m", "lt3d", *map(str, args)]
    print("$ lt3d-fuse", " ".join(cmd[3:]), flush=True)
    subprocess.run(cmd, check=True)


def training_state(run_dir: Path) -> str:
    """``"none"`` (no checkpoint), ``"cut"`` (``last.pt`` holds fewer epochs than its config asks
    for, or is unreadable while an ``epoch_N.pt`` is there) or ``"finished"``.
    """
    last = run_dir / "last.pt"
    if not last.is_file():
        return "cut" if any(run_dir.glob("epoch_*.pt")) else "none"
    try:
        payload = torch.load(last, map_location="cpu", weights_only=True)
    except Exception:  # a cut write; train --resume falls back to the newest epoch_N.pt
        return "cut"
    return "finished" if payload["epoch"] >= payload["config"]["train"]["epochs"] else "cut"


def training_seconds(run_dir: Path) -> float:
    """The training loop's wall time from ``metrics.csv`` (each row's ``wall_s`` counts from its
    process's start, so a resumed run adds one segment per process); NaN without the file.
    """
    metrics_csv = run_dir / "metrics.csv"
    if not metrics_csv.is_file():
        return float("nan")
    with open(metrics_csv, newline="") as fh:
        walls = [float(r["wall_s"]) for r in csv.DictReader(fh)]
    segment_ends = [a for a, b in zip(walls, walls[1:]) if b < a] + walls[-1:]
    return round(sum(segment_ends))


def run_seed(world: Path, detector: str, preset: str, seed: int, out: Path, threads: int) -> dict:
    run = out / f"seed{seed}"
    metrics = run / ("eval2d" if detector == "centernet2" else "eval") / "metrics_summary.json"
    start = time.time()
    if not metrics.is_file():
        state = training_state(run / "train")
        if state != "finished":
            # A session's end may cut a long training: its per-epoch checkpoint is resumed, not
            # taken for the finished run.
            lt3d(
                "train",
                detector,
                "--dataroot",
                world,
                "--split",
                "train",
                "--preset",
                preset,
                "--seed",
                seed,
                "-o",
                run / "train",
                "--threads",
                threads,
                *(["--resume"] if state == "cut" else []),
            )
        pred = run / "test.parquet"
        if not pred.is_file():
            lt3d(
                "detect",
                detector,
                "--checkpoint",
                run / "train" / "last.pt",
                "--dataroot",
                world,
                "--split",
                "test",
                "-o",
                pred,
            )
        gt = out.parent / "gt_test"
        if not (gt / "gt.parquet").is_file():
            lt3d("gt", "--dataroot", world, "--split", "test", "-o", gt)
        lt3d(
            "eval2d" if detector == "centernet2" else "eval",
            "--gt",
            gt,
            "--pred",
            pred,
            "-o",
            metrics.parent,
            "--no-plots",
            "-q",
        )
    summary = json.loads(metrics.read_text())
    # The thread count the weights were trained with, as the checkpoint stored it (a seed-0 run may
    # be the bundled training, made by another command than this one).
    trained = torch.load(run / "train" / "last.pt", map_location="cpu", weights_only=True)
    # train_s is the training's own time (also when a later call only reads the result back);
    # wall_s is this call's, detection and evaluation included.
    row = {
        "seed": seed,
        "threads": trained.get("threads", threads),
        "train_s": training_seconds(run / "train"),
        "wall_s": round(time.time() - start),
    }
    if detector == "centernet2":
        row.update({g: summary["groups"][g]["ap50"] for g in GROUPS})
    else:
        row.update({g: summary["lt3d"]["groups"][g]["0"] for g in GROUPS})
        row["NDS"] = summary["nd_score"]
        row.update({k: summary["tp_errors"][k] for k in TP_ERRORS})
    return row


def mean_sd(values: list[float]) -> str:
    """``mean ± sample sd`` of the finite values; one value has no spread and says so."""
    values = [v for v in values if v == v]
    if not values:
        return "n/a"
    if len(values) == 1:
        return f"{values[0]:.3f} (one seed)"
    return f"{statistics.fmean(values):.3f} ± {statistics.stdev(values):.3f}"


def write_tables(out: Path, detector: str, preset: str, rows: list[dict]) -> str:
    """``seeds.csv`` (a row per seed) and ``seeds.md`` (mean ± sd per column) for the seeds done so far."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_text(out / "seeds.csv", buffer.getvalue())  # atomic: a cut leaves the previous table
    metric = "AP@0.5" if detector == "centernet2" else "mAP (LCA 0)"
    cols = [c for c in rows[0] if c not in ("seed", "threads", "train_s", "wall_s")]
    seeds = ",".join(str(r["seed"]) for r in rows)
    threads = ", ".join(str(r["threads"]) for r in rows)
    spread = f"mean ± sd over {len(rows)} seeds" if len(rows) > 1 else "one seed (no spread yet)"
    lines = [
        f"{detector} {preset}, seeds {seeds} (intra-op threads per seed: {threads}), test split; "
        f"{metric} per group, {spread}",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
        "| " + " | ".join(mean_sd([r[c] for r in rows]) for c in cols) + " |",
    ]
    lines += ["", "Training wall time per seed (s): " + ", ".join(f"{r['seed']}: {r['train_s']}" for r in rows)]
    md = "\n".join(lines) + "\n"
    write_text(out / "seeds.md", md)
    return md


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", type=Path, required=True, help="a world with train and test splits (synth)")
    parser.add_argument("--detector", default="centerpoint")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("out/seeds"))
    args = parser.parse_args()
    out = args.out / f"{args.detector}-{args.preset}"
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in args.seeds.split(","):
        rows.append(run_seed(args.world, args.detector, args.preset, int(seed), out, args.threads))
        # After every seed, so that a session's end mid-way leaves the finished seeds' tables.
        md = write_tables(out, args.detector, args.preset, rows)
    print(md, end="")


if __name__ == "__main__":
    main()

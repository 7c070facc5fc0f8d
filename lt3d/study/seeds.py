"""One detector preset over several training seeds: each seed trains on the world's ``train`` split
and is scored on ``test`` (nothing is chosen on test); the table is mean ± sd per group.

3D detectors are scored by ``eval`` (LT3D mAP at LCA 0 per Many/Medium/Few/All, NDS and its TP
errors), CenterNet2-lite by ``eval2d`` (AP@0.5 per group). Each row records the intra-op thread
count its weights were trained with (results are bit-reproducible per seed only at the same
count). ``OUT/seeds.csv`` (a row a seed) and ``seeds.md`` (mean ± sd) are written anew after each
seed. A seed whose folder holds a finished evaluation is not retrained; a training cut before its
last epoch (a session's end) is resumed from its checkpoint, never taken for the finished run.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lt3d.study.steps import Detect, Evaluate, Evaluate2D, ExportGT, StudyDisplay, StudyStep, Train

GROUPS = ("Many", "Medium", "Few", "All")
TP_ERRORS = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
TRAIN_WORKERS = 2  # train's default data-loader workers


def training_state(run_dir: Path) -> str:
    """``"none"`` (no checkpoint), ``"cut"`` (``last.pt`` holds fewer epochs than its config asks
    for, or is unreadable while an ``epoch_N.pt`` is there) or ``"finished"``.
    """
    from lt3d.detectors.engine.checkpoint import read_payload

    last = run_dir / "last.pt"
    if not last.is_file():
        return "cut" if any(run_dir.glob("epoch_*.pt")) else "none"
    try:
        payload = read_payload(last)
    except Exception:  # a cut write; a resumed training falls back to the newest epoch_N.pt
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


def run_seed(
    world: Path,
    detector: str,
    preset: str,
    seed: int,
    out: Path,
    threads: int,
    display: StudyDisplay | None = None,
) -> dict[str, Any]:
    """Train (or resume), detect on test and evaluate one seed in ``out/seed<N>/``; the test GT is
    exported once, to ``out.parent/gt_test``. Returns the seed's row: its seed, the thread count
    its weights were trained with, the training's own time (``train_s``, also when a later call
    only reads the result back), this call's wall time, and the figures per group.
    """
    import json

    from lt3d.detectors.engine.checkpoint import read_payload
    from lt3d.detectors.engine.device import intra_op_threads

    display = display or StudyDisplay()
    run = out / f"seed{seed}"
    evaluation: StudyStep
    if detector == "centernet2":
        evaluation = Evaluate2D(out.parent / "gt_test", run / "test.parquet", run / "eval2d")
    else:
        evaluation = Evaluate(out.parent / "gt_test", run / "test.parquet", run / "eval", plots=False)
    start = time.time()
    if not evaluation.done.is_file():
        state = training_state(run / "train")
        if state != "finished":
            # A session's end may cut a long training: its per-epoch checkpoint is resumed.
            with intra_op_threads(threads):
                _run(Train(detector, world, run / "train", preset, seed, TRAIN_WORKERS, resume=state == "cut"), display)
        steps: list[StudyStep] = [
            Detect(detector, run / "train" / "last.pt", world, "test", run / "test.parquet", workers=0),
            ExportGT(world, "test", out.parent / "gt_test"),
        ]
        for step in steps:
            if not step.done.exists():
                _run(step, display)
        _run(evaluation, display)
    summary = json.loads(evaluation.done.read_text())
    # The thread count the weights were trained with, as the checkpoint stored it (a seed-0 run may
    # be the bundled training, made by another command).
    trained = read_payload(run / "train" / "last.pt")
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


def _run(step: StudyStep, display: StudyDisplay) -> None:
    from lt3d.study.launchers import command_line

    display.say(command_line(step.argv()))
    step.run(display)


def mean_sd(values: list[float]) -> str:
    """``mean ± sample sd`` of the finite values; one value has no spread and says so."""
    from lt3d.eval.seed_stats import Spread

    values = [v for v in values if v == v]
    if not values:
        return "n/a"
    if len(values) == 1:
        return f"{values[0]:.3f} (one seed)"
    spread = Spread.of(values)
    return f"{spread.mean:.3f} ± {spread.sd:.3f}"


def write_tables(out: Path, detector: str, preset: str, rows: list[dict[str, Any]]) -> str:
    """``seeds.csv`` (a row per seed) and ``seeds.md`` (mean ± sd per column) for the seeds done so far."""
    from lt3d.files import write_text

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


def run_seeds(
    world: Path,
    detector: str,
    preset: str,
    seeds: list[int],
    out: Path,
    threads: int = 2,
    display: StudyDisplay | None = None,
    wrote: Callable[[str], None] | None = None,
) -> str:
    """``run_seed`` for each seed in ``out/<detector>-<preset>/``, the tables written after every
    seed (a session's end mid-way leaves the finished seeds' tables; ``wrote(markdown)`` is told
    each time). Returns the last table's Markdown.
    """
    folder = out / f"{detector}-{preset}"
    folder.mkdir(parents=True, exist_ok=True)
    rows, md = [], ""
    for seed in seeds:
        rows.append(run_seed(world, detector, preset, seed, folder, threads, display))
        md = write_tables(folder, detector, preset, rows)
        if wrote is not None:
            wrote(md)
    return md

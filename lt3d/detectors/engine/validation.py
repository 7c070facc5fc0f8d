"""Evaluation during training: every N epochs the saved checkpoint is run over a held-out split
and scored with the project's evaluator (LT3D mAP at LCA 0 for 3D detectors, COCO AP@0.5 for 2D
ones), through the same code as ``lt3d-fuse detect`` and ``eval``/``eval2d``.

Results go to ``val_metrics.csv`` beside the per-step ``metrics.csv`` (one row per evaluation:
epoch, step, the group metrics), the best checkpoint by the chosen group metric to ``best.pt``,
and the curves to ``val_curve.png``. The split is chosen on: it must be neither the training split
nor ``test``, the split headline figures are reported on.
"""

from __future__ import annotations

import csv
import shutil
from pathlib import Path
from typing import Any

from lt3d.detectors.contract import GROUPS, Validation
from lt3d.errors import LT3DError

VAL_FILE = "val_metrics.csv"


def check_split(val_split: str, train_split: str) -> None:
    if val_split == train_split:
        raise LT3DError(f"`val_split='{val_split}'` is the training split; evaluate on a held-out split (val)")


def evaluate_checkpoint(
    detector: str, checkpoint: Path, validation: Validation, device: str = "cpu"
) -> dict[str, float]:
    """Group metrics of ``checkpoint`` on the validation split: LT3D mAP at LCA 0 (3D) or COCO
    AP@0.5 (2D) per Many/Medium/Few/All.
    """
    from lt3d.detectors.engine.checkpoint import load_checkpoint
    from lt3d.tables.schema import TableKind

    ck = load_checkpoint(detector, checkpoint)
    table = ck.plugin.detect(ck, validation.source, device=device)
    if table is None:  # detect returns the table on rank 0 only
        raise LT3DError("validation: evaluate_checkpoint runs on rank 0, where detection returns its table")
    if table.kind is TableKind.BOXES2D:
        from lt3d.eval.image.evaluate import evaluate_2d

        summary = evaluate_2d(validation.gt, table, ck.taxonomy).summary
        return {g: float(summary["groups"][g]["ap50"]) for g in GROUPS if g in summary["groups"]}
    from lt3d.eval.evaluate import evaluate

    report = evaluate(validation.gt, table)  # the split's GT_DIR: its frames and racks come along
    return {g: v for g, v in report.groups.items() if g in GROUPS}


def record(run_dir: Path, epoch: int, step: int, metrics: dict[str, float], metric: str) -> bool:
    """Append a row to ``val_metrics.csv``; returns whether ``metric`` is the best so far (NaN
    never is).
    """
    path = run_dir / VAL_FILE
    rows = read_rows(path)
    rows = [r for r in rows if int(r["epoch"]) < epoch]  # a resumed run rewrites what follows
    previous = [float(r[metric]) for r in rows if r.get(metric) not in (None, "", "nan")]
    value = metrics.get(metric, float("nan"))
    rows.append({"epoch": epoch, "step": step, **{g: f"{metrics.get(g, float('nan')):.6f}" for g in GROUPS}})
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["epoch", "step", *GROUPS])
        writer.writeheader()
        writer.writerows(rows)
    return value == value and (not previous or value > max(previous))


def read_rows(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def keep_best(last: Path, run_dir: Path) -> Path:
    best = run_dir / "best.pt"
    tmp = run_dir / ".best.pt.tmp"
    shutil.copyfile(last, tmp)
    tmp.replace(best)
    return best


def plot_curves(run_dir: Path, metric_name: str) -> Path | None:
    """The group metrics against the epoch (``val_curve.png``)."""
    from lt3d.plotting import legend_outside, pyplot, save_figure

    rows = read_rows(run_dir / VAL_FILE)
    if not rows:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    epochs = [int(r["epoch"]) for r in rows]
    for group in GROUPS:
        ax.plot(epochs, [float(r[group]) for r in rows], marker="o", label=group)
    ax.set(xlabel="epoch", ylabel=metric_name, title=f"validation during training: {run_dir.name}")
    ax.set_xticks(epochs)
    legend_outside(ax)
    return save_figure(fig, run_dir / "val_curve.png")

"""The training engine shared by the LiDAR detectors.

One loop for every plug-in: class-balanced epochs deterministic in (seed, epoch), AdamW with a
one-cycle schedule, a checkpoint after each epoch (``last.pt`` and ``epoch_N.pt``, atomic),
``config.json`` and a per-step ``metrics.csv`` beside them, a loss-curve PNG at the end. Under
torchrun, DDP with a shard of each epoch per rank; only rank 0 writes.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from lt3d.detectors.base import ClassStats
from lt3d.detectors.config import from_dict, to_dict
from lt3d.detectors.contract import TrainRequest, TrainStep
from lt3d.detectors.data.sampling import epoch_indices
from lt3d.detectors.engine import distributed
from lt3d.detectors.engine.checkpoint import FORMAT, save_checkpoint
from lt3d.detectors.engine.device import amp_dtype_for, resolve_device
from lt3d.detectors.engine.scalars import ScalarLog
from lt3d.detectors.engine.validation import evaluate_checkpoint, keep_best, plot_curves, record
from lt3d.errors import LT3DError, warn
from lt3d.parallel import quiet_loader_worker_signals

if TYPE_CHECKING:
    from lt3d.detectors.contract import DetectorPlugin
    from lt3d.taxonomy import Taxonomy
from lt3d.tables.schema import TableKind

METRIC_FIELDS = ("step", "epoch", "lr", "loss", "parts", "samples_per_s", "wall_s")


def elastic_restart() -> bool:
    """Whether this process is a torchrun restart of its group (``--max-restarts``): the run in its
    folder is then continued (as with ``--resume``), not refused as an existing run.
    """
    import os

    return int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0") or 0) > 0


def _class_stats(source: Any, num_classes: int) -> tuple[ClassStats, list[np.ndarray]]:
    """Class statistics of the training split and, per sample, its GT labels (for CBGS)."""
    boxes, labels = zip(*(source.trainable_gt(i) for i in range(len(source))))
    return ClassStats.from_boxes(np.concatenate(boxes), np.concatenate(labels), num_classes), list(labels)


def check_training_boxes(stats: ClassStats, taxonomy: Taxonomy, num_samples: int) -> None:
    """No training box of any class (the dataset's categories map to none of the taxonomy's: a
    nuScenes world with ``--taxonomy av2``) is an error; classes the head will predict without a
    single training box are named in one warning line.
    """
    if int(stats.counts.sum()) == 0:
        raise LT3DError(
            f"the training split's {num_samples} samples hold no GT box of any class of taxonomy "
            f"'{taxonomy.name}' (its categories map to none of them?); pass `taxonomy` "
            "(that of the dataset's labels)"
        )
    empty = [c for c, n in zip(taxonomy.classes, stats.counts) if n == 0]
    if empty:
        warn(
            f"train: {len(empty)} of {len(taxonomy.classes)} classes have no training box ("
            f"{', '.join(empty[:8])}{' ...' if len(empty) > 8 else ''}); the head still predicts them"
        )


def _loss_curve(metrics_csv: Path, out_png: Path) -> None:
    """The losses per step (log scale), a running mean, and a dotted line at each epoch's start."""
    from lt3d.plotting import legend_outside, pyplot, save_figure

    with metrics_csv.open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return
    plt = pyplot()
    steps = np.array([int(r["step"]) for r in rows])
    epochs = np.array([int(r["epoch"]) for r in rows]) if "epoch" in rows[0] else np.ones(len(rows), int)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(steps, [float(r["loss"]) for r in rows], lw=0.6, alpha=0.4, label="loss")
    parts = json.loads(rows[0]["parts"])
    for name in parts:
        ax.plot(steps, [json.loads(r["parts"])[name] for r in rows], lw=0.6, alpha=0.4, label=name)
    window = max(1, len(rows) // 50)
    smooth = np.convolve([float(r["loss"]) for r in rows], np.ones(window) / window, mode="valid")
    ax.plot(steps[window - 1 :], smooth, color="k", lw=1.5, label=f"loss (mean of {window})")
    for k in np.flatnonzero(np.diff(epochs)) + 1:  # the first step of each later epoch
        ax.axvline(steps[k], color="0.5", linestyle=":", linewidth=0.8)
        ax.text(
            steps[k], 1.0, f" epoch {epochs[k]}", transform=ax.get_xaxis_transform(), fontsize=7, va="top", color="0.35"
        )
    ax.set(xlabel="step", ylabel="loss", yscale="log", title=f"training loss: {metrics_csv.parent.name}")
    legend_outside(ax)
    save_figure(fig, out_png)


def _describe_checkpoint(path: Path, detector: str) -> tuple[dict[str, Any] | None, str | None]:
    """(payload, None) for a training checkpoint of ``detector`` at ``path``, else (None, what the
    file is instead): a folder, an empty or unreadable file, inference-only weights, another
    detector's checkpoint.
    """
    if path.is_dir():
        return None, f"{path.name}: a folder, not a checkpoint"
    try:
        size = path.stat().st_size
    except OSError as exc:
        return None, f"{path.name}: {exc.strerror or exc}"
    if size == 0:
        return None, f"{path.name}: an empty file (0 bytes)"
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's advice to pass weights_only=False is not ours
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types on a cut, corrupt or foreign file
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:120]
        return None, f"{path.name}: not a checkpoint this toolkit wrote ({first})"
    if not isinstance(payload, dict) or "model" not in payload:
        return None, f"{path.name}: not an lt3d training checkpoint"
    if payload.get("detector") not in (None, detector):
        return None, f"{path.name}: a {payload.get('detector')} checkpoint, not {detector}"
    if "optimizer" not in payload or "epoch" not in payload:
        return None, f"{path.name}: inference-only weights (no optimiser state), which cannot be resumed"
    return payload, None


def _resume_checkpoint(run_dir: Path, say: Callable[[str], None], detector: str) -> tuple[dict[str, Any], Path]:
    """The payload ``resume`` continues from and its file: ``last.pt``, or where it is missing
    or unreadable (cut by a full disk, an interrupt in an older version) the newest readable
    ``epoch_N.pt``, named in one line; none readable is an LT3DError naming the run folder and
    what each file is. A ``last.pt`` that is a folder is refused outright: the first epoch's
    checkpoint could not be written over it.
    """
    last = run_dir / "last.pt"
    if last.is_dir():
        raise LT3DError(f"`resume`: {last} is a folder, not a checkpoint; move it away or choose another folder")
    problems = []
    for path in _checkpoints_in(run_dir):
        payload, problem = _describe_checkpoint(path, detector)
        if problem is not None or payload is None:
            problems.append(problem or f"{path.name}: unreadable")
            continue
        if path != last:
            say(f"resume: {problems[0] if problems else 'last.pt is missing'}; resuming from {path.name}")
        return payload, path
    if not problems:
        raise LT3DError(f"`resume`: no checkpoint in {run_dir} to resume from (last.pt or epoch_N.pt)")
    raise LT3DError(f"`resume`: no readable checkpoint in {run_dir} to resume from ({'; '.join(problems)})")


def _config_diff(stored: dict[str, Any], current: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted names of the fields that differ (``train.epochs``), nested dicts walked."""
    out = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _config_diff(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}")
    return out


def _stored_config(cls: type, stored: dict[str, Any] | None) -> dict[str, Any] | None:
    """A checkpoint's config as ``to_dict`` writes it today: fields added since the run was saved
    take their defaults (so an older run still resumes); an unreadable config stays as stored.
    """
    if stored is None:
        return None
    try:
        return to_dict(from_dict(cls, stored))
    except (TypeError, ValueError):
        return stored


def _checkpoints_in(run_dir: Path) -> list[Path]:
    """The run folder's checkpoints, newest first: ``last.pt``, then ``epoch_N.pt`` by N."""

    def epoch_of(path: Path) -> int:
        tail = path.stem.removeprefix("epoch_")
        return int(tail) if tail.isdigit() else -1

    epochs = sorted(run_dir.glob("epoch_*.pt"), key=epoch_of, reverse=True) if run_dir.is_dir() else []
    return [p for p in (run_dir / "last.pt", *epochs) if p.exists()]


def train(plugin: type[DetectorPlugin], cfg: Any, source: Any, request: TrainRequest) -> Path:
    """Train ``plugin`` with ``cfg`` on ``source``; returns the path of ``last.pt``.

    Raises ``LT3DError`` for an unusable request (no CUDA, ``resume`` without a checkpoint, a
    resume whose config differs) and when the loss stops being finite (naming the step; the last
    good checkpoint stays).
    """
    device = resolve_device(request.device)
    ctx = distributed.setup(request.device)
    # What is worth a line, told on rank 0 only (the other ranks would repeat it).
    say = request.say if request.say is not None and ctx.is_main else lambda _line: None
    if request.validation is not None and ctx.enabled:
        raise LT3DError(
            "evaluation during training (`validation`) runs in a single process; under torchrun "
            "evaluate the epoch checkpoints afterwards (lt3d-fuse detect and eval)"
        )
    run_dir = request.run_dir
    last = run_dir / "last.pt"
    resume_payload = None
    if not request.resume and elastic_restart() and _checkpoints_in(run_dir):
        say(f"torchrun restarted the group: resuming the run in {run_dir}")
        request = replace(request, resume=True)
    if request.resume:
        resume_payload, resume_path = _resume_checkpoint(run_dir, say, request.detector)
        current = to_dict(cfg)
        stored = _stored_config(type(cfg), resume_payload.get("config"))
        if stored != current:
            stored = stored or {}
            # Compared after normalising, so fields added since the run was saved are not listed.
            diff = _config_diff(stored, current)
            if diff == ["train.epochs"] and int(resume_payload.get("epoch", 0)) >= int(
                stored.get("train", {}).get("epochs", 0)
            ):
                raise LT3DError(
                    f"`resume`: train.epochs: the run in {run_dir} finished its "
                    f"{stored['train']['epochs']} epochs, and a finished run cannot be extended (its "
                    "learning-rate schedule has ended); start a new folder"
                )
            raise LT3DError(
                f"`resume`: the options differ from the run in {run_dir} (fields: {', '.join(diff)}); "
                f"resume with the same options"
            )
        # The data, split and seed are part of the run too: resuming on other samples would
        # replace the checkpoint's training-sample list (what the overlap guard reads).
        changed = [
            name
            for name, same in (
                ("seed", resume_payload.get("seed") == request.seed),
                (
                    "training samples (dataroot/split)",
                    list(resume_payload.get("train_samples") or []) == list(source.sample_tokens),
                ),
            )
            if not same
        ]
        if changed:
            raise LT3DError(
                f"`resume`: the run in {run_dir} differs in {', '.join(changed)}; resume with the same "
                f"data, split and seed"
            )
        done = int(resume_payload.get("epoch", 0))
        if done >= cfg.train.epochs:
            # A finished run (say one copied into a study folder to reuse it) is checked above
            # and kept as it is; only a last.pt cut after the final epoch is written again.
            if ctx.is_main:
                if resume_path != last:
                    save_checkpoint(resume_payload, last)
                say(f"resume: the run in {run_dir} is finished ({done} of {cfg.train.epochs} epochs); nothing to train")
            distributed.shutdown(ctx)
            return last
    elif ctx.is_main:
        held = _checkpoints_in(run_dir)
        if held:
            raise LT3DError(
                f"{run_dir}: already holds a run ({held[0].name}); pass `resume=True` or choose another folder"
            )

    tax = source.taxonomy
    if not hasattr(source, "trainable_gt"):
        raise LT3DError("training needs a nuScenes-format dataroot with annotations (`dataroot`)")
    torch.manual_seed(request.seed)
    stats, sample_labels = _class_stats(source, len(tax.classes))
    if ctx.is_main:
        check_training_boxes(stats, tax, len(source))
    tcfg = cfg.train

    def indices_for(epoch: int) -> np.ndarray:
        balanced = tcfg.cbgs and epoch < tcfg.epochs - tcfg.cbgs_off_last
        order = epoch_indices(
            len(source), sample_labels, len(tax.classes), epoch, request.seed, balanced, tcfg.samples_per_epoch
        )
        per_step = tcfg.batch_size * ctx.world_size
        order = order[: len(order) // per_step * per_step]
        return order[ctx.rank :: ctx.world_size]

    steps_per_epoch = len(indices_for(0)) // tcfg.batch_size
    if steps_per_epoch == 0:
        raise LT3DError(
            f"the training split has {len(source)} samples: too few for batch size {tcfg.batch_size}"
            f" x {ctx.world_size} process(es)"
        )
    # Only now the model and the training set (which writes the run folder's paste database): a
    # request refused above leaves no folder behind.
    # The model contract (lt3d.detectors.base) is structural: loss, detect, targets beside forward.
    model: Any = plugin.build(cfg, tax, stats).to(device)
    training_data = plugin.training_set(model, cfg, source, request, ctx)
    dataset: Any = training_data[0]  # its epoch is set each epoch (the sampling and augmentation seeds)
    collate_fn = training_data[1]
    total_steps = steps_per_epoch * tcfg.epochs
    optimizer = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer,
        max_lr=tcfg.lr,
        total_steps=total_steps,
        pct_start=tcfg.warmup_fraction,
        div_factor=10.0,
        final_div_factor=100.0,
    )
    ema = _Ema(model, tcfg.ema) if tcfg.ema > 0 else None
    start_epoch, step = 0, 0
    if resume_payload is not None:
        model.load_state_dict(resume_payload["model_raw"] if ema else resume_payload["model"])
        if ema:
            ema.model.load_state_dict(resume_payload["model"])
        optimizer.load_state_dict(resume_payload["optimizer"])
        scheduler.load_state_dict(resume_payload["scheduler"])
        start_epoch, step = int(resume_payload["epoch"]), int(resume_payload["step"])
    # A checkpoint written within an epoch (checkpoint_every): that epoch's first batches are done.
    skip_steps = int(resume_payload.get("epoch_step", 0)) if resume_payload is not None else 0
    amp_dtype = amp_dtype_for(device) if request.amp else None
    # fp16 gradients underflow without loss scaling; bf16 keeps float32's exponent range.
    scaler = torch.amp.GradScaler(device.type, enabled=amp_dtype is torch.float16)
    net = model
    if ctx.enabled:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[ctx.local_rank] if device.type == "cuda" else None
        )
    reduce = distributed.count_mean(ctx)

    meta = {
        "format": FORMAT,
        "detector": plugin.name,
        "preset": request.preset,
        "config": to_dict(cfg),
        "taxonomy": {"name": tax.name, "classes": list(tax.classes)},
        "class_stats": stats.to_dict(),
        "train_samples": list(source.sample_tokens),
        "sweeps_used": source.sweeps_used,
        "seed": request.seed,
        # Results are bit-reproducible per seed only at the same intra-op thread count.
        "threads": torch.get_num_threads(),
    }
    metrics_csv = run_dir / "metrics.csv"
    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(
            json.dumps({k: v for k, v in meta.items() if k != "train_samples"}, indent=1)
        )
        _truncate_metrics(metrics_csv, step)
    report = request.progress if ctx.is_main else None
    scalars = ScalarLog(run_dir if ctx.is_main else None, request.log)
    start = time.time()

    def checkpoint(rows: list[dict[str, Any]], paths: list[Path], **position: int) -> None:
        """Rank 0: the steps' metrics appended, then the run's state at ``position`` (epoch, step,
        and within an epoch its epoch_step) written to ``paths`` in order.
        """
        _append_metrics(metrics_csv, rows)
        scalars.steps(rows)
        payload = {
            **meta,
            "model": (ema.model if ema else model).state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            **position,
        }
        if ema:
            payload["model_raw"] = model.state_dict()
        for path in paths:
            save_checkpoint(payload, path)

    try:
        for epoch in range(start_epoch, tcfg.epochs):
            dataset.epoch = epoch
            order = indices_for(epoch)
            if epoch == start_epoch and skip_steps:
                order = order[skip_steps * tcfg.batch_size :]
            loader = torch.utils.data.DataLoader(
                dataset,
                batch_size=tcfg.batch_size,
                sampler=order.tolist(),
                worker_init_fn=quiet_loader_worker_signals,
                num_workers=request.workers,
                collate_fn=collate_fn,
                drop_last=True,
                persistent_workers=False,
                pin_memory=device.type == "cuda",
            )
            net.train()
            rows = []
            for batch in loader:
                t0 = time.time()
                batch = {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
                # Forward and loss under autocast (CenterNet2's second stage runs inside its loss);
                # autocast keeps reductions, logs and exps in float32.
                with torch.autocast(device.type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None):
                    out = net(*plugin.model_inputs(batch))
                    losses = model.loss(out, batch, reduce)
                loss = losses["loss"].float()
                if not distributed.all_true(ctx, bool(torch.isfinite(loss).item())):
                    raise LT3DError(
                        f"training diverged: the loss is not finite at step {step + 1} (epoch {epoch + 1});"
                        f" the last good checkpoint is {last if last.exists() else 'none (first epoch)'}"
                    )
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                scaler.unscale_(optimizer)  # clip the true gradients, not the scaled ones
                torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
                scaler.step(optimizer)
                scaler.update()
                scheduler.step()
                step += 1
                if ema:
                    ema.update(model, step)
                rate = batch["batch_size"] * ctx.world_size / max(time.time() - t0, 1e-9)
                parts = {k: round(float(v.detach()), 5) for k, v in losses.items() if k != "loss"}
                rows.append(
                    {
                        "step": step,
                        "epoch": epoch + 1,
                        "lr": f"{scheduler.get_last_lr()[0]:.6g}",
                        "loss": f"{float(loss.detach()):.5f}",
                        "parts": json.dumps(parts),
                        "samples_per_s": f"{rate:.2f}",
                        "wall_s": f"{time.time() - start:.1f}",
                    }
                )
                if report is not None:
                    end = step % steps_per_epoch == 0
                    report(TrainStep(epoch + 1, tcfg.epochs, step, total_steps, float(loss.detach()), parts, rate, end))
                in_epoch = step - epoch * steps_per_epoch
                if request.checkpoint_every and in_epoch % request.checkpoint_every == 0 and in_epoch < steps_per_epoch:
                    if ctx.is_main:  # mid-epoch: last.pt only, with how far into its epoch it is
                        checkpoint(rows, [last], epoch=epoch, step=step, epoch_step=in_epoch)
                        rows = []
                    distributed.barrier(ctx)
            if ctx.is_main:
                # last.pt first: an interrupt between the two writes still leaves the newest
                # epoch resumable.
                checkpoint(rows, [last, run_dir / f"epoch_{epoch + 1}.pt"], epoch=epoch + 1, step=step)
                if request.validation is not None and request.validation.due(epoch + 1, tcfg.epochs):
                    _validate(plugin.name, last, run_dir, epoch + 1, step, request, scalars, say)
            distributed.barrier(ctx)
    finally:
        scalars.close()
    if ctx.is_main:
        _loss_curve(metrics_csv, run_dir / "loss_curve.png")
        if request.validation is not None:
            plot_curves(run_dir, "AP@0.5" if plugin.output_kind is TableKind.BOXES2D else "mAP (LCA 0)")
    distributed.shutdown(ctx)
    return last


def _validate(
    detector: str,
    last: Path,
    run_dir: Path,
    epoch: int,
    step: int,
    request: TrainRequest,
    scalars: ScalarLog,
    say: Callable[[str], None],
) -> None:
    """Score the epoch's checkpoint on the validation split; keep it as best.pt when its metric is
    the best so far; one line through ``say`` (train's rank-0 line).
    """
    validation = request.validation
    if validation is None:
        return
    metrics = evaluate_checkpoint(detector, last, validation, request.device)
    scalars.validation(validation.val_split, metrics, step)
    best = record(run_dir, epoch, step, metrics, validation.best_metric)
    if best:
        keep_best(last, run_dir)
    text = " ".join(f"{g} {v:.4f}" for g, v in metrics.items())
    say(f"{validation.val_split} after epoch {epoch}: {text}{' (best so far: best.pt)' if best else ''}")


class _Ema:
    """An exponential moving average of a model's weights (buffers such as batch-norm running
    statistics are copied as they are).
    """

    def __init__(self, model: torch.nn.Module, decay: float):
        import copy

        self.model = copy.deepcopy(model).eval()
        self.decay = decay
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module, step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))
        for e, p in zip(self.model.parameters(), model.parameters()):
            e.mul_(d).add_(p.detach(), alpha=1 - d)
        for mine, theirs in zip(self.model.buffers(), model.buffers()):
            mine.copy_(theirs)


def _truncate_metrics(path: Path, step: int) -> None:
    """Keep the rows up to ``step`` (a resumed run rewrites the steps after its checkpoint)."""
    if not path.is_file():
        return
    with path.open() as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["step"]) <= step]
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, METRIC_FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def _append_metrics(path: Path, rows: list[dict[str, Any]]) -> None:
    new = not path.is_file()
    with path.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, METRIC_FIELDS)
        if new:
            writer.writeheader()
        writer.writerows(rows)

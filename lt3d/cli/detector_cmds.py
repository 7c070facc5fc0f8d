"""``detectors``, ``train`` and ``detect``: the detector plug-ins from the command line.

Torch is imported inside the commands only, so ``lt3d-fuse --help`` stays torch-free.
"""

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

if TYPE_CHECKING:
    from lt3d.data.datasets import DatasetSplit
    from lt3d.detectors.contract import DetectorPlugin, Validation

import typer

from lt3d.cli.app import app
from lt3d.cli.shared_options import OverwriteOpt
from lt3d.errors import LT3DError
from lt3d.options import check_ranges, check_seeds


@app.command("detectors")
def detectors_command(
    name: Annotated[str | None, typer.Argument(help="A detector, for --show-config.")] = None,
    show_config: Annotated[
        bool,
        typer.Option(
            "--show-config",
            help="Print the detector's config as JSON (what `train --config` reads and a run's config.json holds).",
        ),
    ] = False,
    preset: Annotated[str, typer.Option(help="The preset --show-config prints.")] = "tiny",
) -> None:
    """List the detector plug-ins (modality, presets, output table kind), or print one's config."""
    if show_config or name is not None:
        from lt3d.detectors import registry
        from lt3d.detectors.config import to_dict

        if name is None:
            raise LT3DError("--show-config needs a detector name (lt3d-fuse detectors centerpoint --show-config)")
        plugin = registry.get(name)
        presets = plugin.presets()
        if preset not in presets:
            raise LT3DError(f"unknown preset '{preset}' for {name}; known: {', '.join(presets)}")
        typer.echo(json.dumps(to_dict(presets[preset]), indent=1))
        return
    from rich.console import Console
    from rich.table import Table as RichTable

    from lt3d.detectors import registry
    from lt3d.detectors.engine.checkpoint import BUNDLED, bundled_path

    table = RichTable(title="lt3d detector plug-ins")
    for col in ("name", "modality", "output", "presets", "bundled", "description"):
        table.add_column(col)
    for name in registry.names():
        plugin = registry.get(name)
        bundled = ", ".join(b for b in BUNDLED if bundled_path(name, b).is_file()) or "-"
        table.add_row(
            name,
            plugin.modality,
            plugin.output_kind.value,
            ", ".join(plugin.presets()),
            bundled,
            getattr(plugin, "description", ""),
        )
    Console(width=160).print(table)


@app.command("train")
def train_command(
    detector: Annotated[str, typer.Argument(help="Detector name (see `lt3d-fuse detectors`).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Run folder (checkpoints, config.json, metrics.csv).")],
    *,
    dataroot: Annotated[Path, typer.Option(help="nuScenes-format dataset root (real nuScenes or `lt3d-fuse synth`).")],
    version: Annotated[str | None, typer.Option(help="Dataset version (default: the one present).")] = None,
    split: Annotated[
        str, typer.Option(help="Training split: train, mini_train, a splits.json name or a scene-list file.")
    ] = "train",
    preset: Annotated[str, typer.Option(help="tiny (CPU, minutes) | small (CPU, ~1 h) | full (GPU).")] = "tiny",
    epochs: Annotated[int | None, typer.Option(help="Override the preset's epochs (= --set train.epochs=N).")] = None,
    batch_size: Annotated[
        int | None, typer.Option(help="Samples per step, per process under torchrun (= --set train.batch_size=N).")
    ] = None,
    lr: Annotated[float | None, typer.Option(help="Peak learning rate (= --set train.lr=X).")] = None,
    samples_per_epoch: Annotated[
        int | None, typer.Option(help="Samples drawn per epoch (= --set train.samples_per_epoch=N).")
    ] = None,
    hierarchy: Annotated[
        bool | None, typer.Option("--hierarchy/--no-hierarchy", help="Coarse + object targets (default on).")
    ] = None,
    head: Annotated[str | None, typer.Option(help="group-free | multi-group (CenterPoint).")] = None,
    config: Annotated[
        Path | None,
        typer.Option("--config", help="A config file (TOML or JSON, e.g. a run's config.json) merged onto the preset."),
    ] = None,
    sets: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="Override one field, by dotted path: --set train.lr=0.001 --set head_channels=96 (repeatable; "
            "applied after --config and the shorthand flags).",
        ),
    ] = None,
    taxonomy: Annotated[str, typer.Option(help="Label taxonomy.")] = "nuscenes-lt3d",
    device: Annotated[str, typer.Option(help="cpu or cuda[:N].")] = "cpu",
    workers: Annotated[int, typer.Option(help="Data-loader worker processes.")] = 2,
    seed: Annotated[int, typer.Option(help="Seed of the initialisation, sampling and augmentation.")] = 0,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --output from last.pt.")] = False,
    threads: Annotated[int | None, typer.Option(help="Torch intra-op threads (default: torch's).")] = None,
    val_split: Annotated[
        str | None,
        typer.Option(help="Evaluate on this held-out split during training (never the training split or test)."),
    ] = None,
    eval_every: Annotated[int, typer.Option(help="With --val-split: epochs between evaluations (and the last).")] = 1,
    best_metric: Annotated[
        str, typer.Option(help="With --val-split: the group whose metric picks best.pt (Many, Medium, Few, All).")
    ] = "All",
    amp: Annotated[
        bool,
        typer.Option("--amp", help="Mixed precision: float16 autocast + GradScaler on CUDA, bfloat16 autocast on CPU."),
    ] = False,
    log: Annotated[
        str,
        typer.Option(
            "--log",
            help="csv (metrics.csv) or tensorboard (also event files under "
            "RUN/tensorboard; needs the tensorboard package).",
        ),
    ] = "csv",
    checkpoint_every: Annotated[
        int,
        typer.Option(
            help="Also write last.pt every N steps within an epoch (0: at epoch "
            "ends only); a resume continues mid-epoch."
        ),
    ] = 0,
) -> None:
    """Train a detector; a checkpoint per epoch, resumable, a loss curve at the end; with
    --val-split, evaluation every --eval-every epochs (val_metrics.csv, best.pt, val_curve.png).
    """
    import torch

    from lt3d.detectors import registry
    from lt3d.detectors.contract import TrainRequest
    from lt3d.detectors.engine.device import resolve_device
    from lt3d.detectors.engine.scalars import check_log_kind
    from lt3d.detectors.engine.train import train

    check_seeds({"--seed": seed})
    plugin = registry.get(detector)
    from lt3d.detectors.config_overrides import resolve_config

    # The shorthand flags are --set assignments by another name; the library's messages name the
    # fields, said here as the flags that set them.
    shorthands = {
        "train.epochs": ("--epochs", epochs),
        "train.batch_size": ("--batch-size", batch_size),
        "train.lr": ("--lr", lr),
        "train.samples_per_epoch": ("--samples-per-epoch", samples_per_epoch),
        "hierarchy": ("--hierarchy", hierarchy),
        "head": ("--head", head),
    }
    given = {key: value for key, (_, value) in shorthands.items() if value is not None}
    try:
        cfg = resolve_config(plugin, preset, config_file=config, overrides=given, sets=sets)
    except LT3DError as exc:
        raise _in_shorthand_terms(exc, "train", shorthands, given) from None
    resolve_device(device)
    check_ranges(
        {"--workers": (workers, 0), "--threads": (threads, 1), "--checkpoint-every": (checkpoint_every, 0)}
    )  # before torch, which raises a traceback
    check_log_kind(log)
    if threads is not None:
        torch.set_num_threads(threads)
    from lt3d.data.datasets import DatasetSplit

    dataset = DatasetSplit(dataroot=dataroot, version=version, split=split)
    source = plugin.open_source(cfg, dataset, taxonomy=taxonomy)
    sweeps_used = getattr(source, "sweeps_used", None)  # LiDAR sources say how many sweeps they aggregate
    if sweeps_used is not None and sweeps_used < cfg.train.nsweeps:
        typer.echo(
            f"note: {dataroot} has {sweeps_used} sweep(s) per keyframe; the preset asks for "
            f"{cfg.train.nsweeps}, so {sweeps_used} are used",
            err=True,
        )
    validation = None
    if val_split is not None:
        validation = _validation(plugin, cfg, dataset, val_split, taxonomy, eval_every, best_metric)
    start = time.time()
    from lt3d.cli.progress import TrainProgress

    with TrainProgress() as progress:
        request = TrainRequest(
            detector,
            preset,
            output,
            device,
            workers,
            seed,
            resume,
            progress=progress,
            say=progress.say,
            validation=validation,
            amp=amp,
            log=log,
            checkpoint_every=checkpoint_every,
        )
        last = train(plugin, cfg, source, request)
    unit = f"{plugin.unit}s"
    seen = (
        f"{cfg.train.epochs} x {cfg.train.samples_per_epoch} {unit} seen"
        if cfg.train.samples_per_epoch
        else f"{cfg.train.epochs} epochs"
    )
    typer.echo(
        f"trained {detector} ({preset}) on a split of {len(source)} {unit} ({seen}) in "
        f"{time.time() - start:.0f} s; checkpoint {last}"
    )
    if device.startswith("cuda"):
        typer.echo(f"peak GPU memory {torch.cuda.max_memory_allocated() / 2**30:.2f} GiB")


def _in_shorthand_terms(error: LT3DError, command: str, shorthands: dict[str, Any], given: dict[str, Any]) -> LT3DError:
    """``error`` (a config's) in this command's terms, a config field said as its shorthand flag only
    where that flag was given (a field set by ``--config`` or ``--set`` is named as in the config).
    """
    from lt3d.cli.app import load_command
    from lt3d.cli.terms import Flag, command_flags, error_in_command_terms

    flags = command_flags(load_command(command))
    flags = {name: flag for name, flag in flags.items() if name not in shorthands}
    said = {field: Flag(shorthands[field][0]) for field in given}
    return error_in_command_terms(error, flags | said, plain=True)


def _validation(
    plugin: "type[DetectorPlugin]",
    cfg: Any,
    training: "DatasetSplit",
    val_split: str,
    taxonomy: str,
    every: int,
    metric: str,
) -> "Validation":
    """The held-out split's source and GT for evaluation during training."""
    from dataclasses import replace

    from lt3d.data.datasets import read_dataset_gt
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.detectors.contract import Validation, check_validation_options
    from lt3d.detectors.engine.validation import check_split
    from lt3d.tables.schema import TableKind

    check_split(val_split, training.split)
    check_validation_options(every, metric, val_split)  # before any data is read
    held_out = replace(training, split=val_split)
    gt = read_dataset_gt(held_out, taxonomy)
    if plugin.output_kind is TableKind.BOXES2D:  # scored by eval2d, against the projected GT
        gt = replace(gt, gt2d=project_gt_2d(gt.table("gt"), gt.table("cameras")))
    source = plugin.open_source(cfg, held_out, taxonomy=taxonomy)
    return Validation(source, gt, every, metric, val_split)


@app.command("detect")
def detect_command(
    detector: Annotated[str, typer.Argument(help="Detector name (see `lt3d-fuse detectors`).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Boxes3D table to write (.parquet or .json).")],
    *,
    checkpoint: Annotated[str, typer.Option(help="Checkpoint file, or a bundled name (synth-tiny).")],
    dataroot: Annotated[Path | None, typer.Option(help="nuScenes-format dataset root.")] = None,
    version: Annotated[str | None, typer.Option(help="Dataset version (default: the one present).")] = None,
    split: Annotated[str, typer.Option(help="Split to detect on.")] = "val",
    infos: Annotated[Path | None, typer.Option(help="mmdet3d infos JSON instead of --dataroot.")] = None,
    av2_root: Annotated[
        Path | None, typer.Option(help="AV2 sensor root instead of --dataroot (ego-frame output).")
    ] = None,
    batch_size: Annotated[int, typer.Option(help="Samples per forward pass.")] = 4,
    device: Annotated[str, typer.Option(help="cpu or cuda[:N].")] = "cpu",
    workers: Annotated[int, typer.Option(help="Data-loader worker processes.")] = 0,
    score_threshold: Annotated[
        float | None, typer.Option(help="Drop boxes scoring lower (= --set score_threshold=X; default: the config's).")
    ] = None,
    taxonomy: Annotated[str | None, typer.Option(help="Refuse a checkpoint trained for another taxonomy.")] = None,
    variant: Annotated[
        str | None,
        typer.Option(
            help="Hierarchy scores: fine | object | coarse | both (x P(object), x P(coarse); "
            "= --set inference_variant=NAME)."
        ),
    ] = None,
    threads: Annotated[int | None, typer.Option(help="Torch intra-op threads (default: torch's).")] = None,
    test_flip: Annotated[
        bool | None,
        typer.Option(
            "--test-flip/--no-test-flip",
            help="Test-time flips: centernet2 also detects on the mirrored image and merges; centerpoint "
            "averages its maps over the cloud mirrored across x, y and both (= --set test_flip=true; "
            "default: the config's).",
        ),
    ] = None,
    soft_nms_sigma: Annotated[
        float | None,
        typer.Option(
            help="Gaussian Soft-NMS sigma, 0 for greedy NMS (centernet2; = --set soft_nms_sigma=X; default: the "
            "config's)."
        ),
    ] = None,
    class_score_weight: Annotated[
        float | None,
        typer.Option(
            help="w in P(O)^(1-w) P(C|O)^w (centernet2; = --set class_score_weight=X; default: the config's)."
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="A file (TOML or JSON) of inference settings merged onto the checkpoint's config; a run's "
            "config.json sets them to that run's.",
        ),
    ] = None,
    sets: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="Change one inference setting: --set score_threshold=0.2 --set nms_iou=0.3 (repeatable; applied "
            "after --config and the shorthand flags; the fields the weights were trained for are refused).",
        ),
    ] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Run a detector over a split and write one table (Boxes3D; Boxes2D for 2D detectors), every sample declared."""
    import os

    import torch

    from lt3d.detectors.engine.checkpoint import load_checkpoint
    from lt3d.detectors.engine.device import resolve_device
    from lt3d.detectors.files import check_detect_output, detect_to_file

    if batch_size < 1:
        raise LT3DError(f"--batch-size must be >= 1, got {batch_size}")
    check_ranges({"--workers": (workers, 0), "--threads": (threads, 1)})  # before torch, which raises a traceback
    from lt3d.data.datasets import DatasetSplit
    from lt3d.detectors import registry

    dataset = DatasetSplit(dataroot=dataroot, version=version, split=split, infos=infos, av2_root=av2_root)

    plugin = registry.get(detector)
    # Before any work: a detection run of minutes must not end by replacing an earlier table
    # (as the table commands, detect refuses an existing output unless --overwrite).
    check_detect_output(plugin, output, overwrite)
    resolve_device(device)
    if threads is not None:
        torch.set_num_threads(threads)
    ck = load_checkpoint(detector, checkpoint, taxonomy)
    from dataclasses import replace

    from lt3d.detectors.inference import with_inference_settings

    # The shorthand flags are inference settings by another name: the library checks them all,
    # and its messages name the settings, which are said here as the flags that set them.
    shorthands = {
        "score_threshold": ("--score-threshold", score_threshold),
        "inference_variant": ("--variant", variant),
        "test_flip": ("--test-flip", test_flip),
        "soft_nms_sigma": ("--soft-nms-sigma", soft_nms_sigma),
        "class_score_weight": ("--class-score-weight", class_score_weight),
    }
    given = {name: value for name, (_, value) in shorthands.items() if value is not None}
    try:
        settings = with_inference_settings(ck.config, detector, config_file=config, settings=given, sets=sets or [])
    except LT3DError as exc:
        raise _in_shorthand_terms(exc, "detect", shorthands, given) from None
    ck = replace(ck, config=settings)
    start = time.time()
    from functools import partial

    from lt3d.cli.progress import count_progress

    rank0 = os.environ.get("RANK", "0") == "0"
    unit = plugin.unit
    detected = detect_to_file(
        plugin,
        ck,
        output,
        dataset,
        device=device,
        batch_size=batch_size,
        workers=workers,
        counting=partial(count_progress, f"detect {detector}", enabled=rank0, unit=f"{unit}s"),
    )
    table = detected.table
    if table is None:
        return
    elapsed = time.time() - start
    frame = f" ({table.frame.value} frame)" if table.frame is not None else ""
    typer.echo(
        f"wrote {output}: {len(table)} boxes on {detected.samples} samples{frame} in "
        f"{elapsed:.1f} s ({1000 * elapsed / detected.units:.0f} ms/{unit})"
    )

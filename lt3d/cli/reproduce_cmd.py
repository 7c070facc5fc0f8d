"""``lt3d-fuse reproduce``: the LT3D study (the paper's Table 1 / 3 rows) on a generated world.

The study is ``lt3d.study`` (``run_study``); this command reads its options, shows its progress
and prints its table.
"""

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

if TYPE_CHECKING:
    from lt3d.study.launchers import JobsLauncher

import typer

from lt3d.cli.app import app
from lt3d.errors import LT3DError
from lt3d.options import check_ranges, check_seeds


def parse_slurm_extra(items: list[str] | None) -> dict[str, str]:
    """``["account=lt3d", "qos=high"]`` -> {"account": "lt3d", "qos": "high"}."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise LT3DError(f"--slurm-extra takes key=value (an sbatch option), got '{item}'")
        out[key.strip().replace("-", "_")] = value.strip()
    return out


def _launcher(
    name: str,
    output: Path,
    jobs: int,
    partition: str | None,
    gpus: int,
    time_min: int,
    parallelism: int,
    extra: list[str] | None,
) -> "JobsLauncher | None":
    """The launcher of ``--launcher`` (None: local), its options checked before any work."""
    from lt3d.study.launchers import LAUNCHERS, LocalJobsLauncher, SlurmLauncher, SlurmOptions, check_submitit

    if name not in LAUNCHERS:
        raise LT3DError(f"--launcher must be one of {', '.join(LAUNCHERS)}, got '{name}'")
    check_ranges(
        {
            "--jobs": (jobs, 1),
            "--slurm-gpus-per-job": (gpus, 0),
            "--slurm-time": (time_min, 1),
            "--slurm-array-parallelism": (parallelism, 1),
        }
    )
    options = SlurmOptions(
        partition=partition,
        gpus_per_job=gpus,
        time_min=time_min,
        array_parallelism=parallelism,
        extra=parse_slurm_extra(extra),
    )
    if name == "local":
        return None
    check_submitit()
    return LocalJobsLauncher(output, jobs) if name == "submitit-local" else SlurmLauncher(output, options)


def _seed_list(text: str | None, seed: int) -> list[int]:
    check_seeds({"--seed": seed})
    if text is None:
        return [seed]
    try:
        seeds = [int(part) for part in text.split(",")]
    except ValueError:
        raise LT3DError(f"--seeds must be comma-separated integers, e.g. 0,1,2; got '{text}'") from None
    if len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise LT3DError(f"--seeds must be distinct integers >= 0, got '{text}'")
    check_seeds({"--seeds": max(seeds)})
    return seeds


@app.command("reproduce")
def reproduce_command(
    output: Annotated[Path, typer.Option("-o", "--output", help="Study folder (re-running resumes it).")] = Path(
        "study"
    ),
    *,
    scenes: Annotated[int, typer.Option(help="Scenes of the generated world.")] = 40,
    samples_per_scene: Annotated[int, typer.Option(help="Keyframes per scene.")] = 20,
    preset: Annotated[
        str,
        typer.Option(
            help="tiny (CPU, minutes per model), small (about an hour each) or full (the "
            "published settings: a GPU day or more each; see --launcher)."
        ),
    ] = "tiny",
    seed: Annotated[int, typer.Option(help="Seed of the world (and of the trainings without --seeds).")] = 0,
    seeds: Annotated[
        str | None,
        typer.Option(
            help="Training seeds, e.g. 0,1,2: the study runs once per seed on the "
            "one world (seed<N>/ each) and table.md shows mean ± sd."
        ),
    ] = None,
    tail_boost: Annotated[
        float, typer.Option(help="Class-frequency exponent of the world (< 1 flattens the tail).")
    ] = 0.5,
    dataroot: Annotated[
        Path | None, typer.Option(help="A nuScenes-format dataroot instead of a generated world.")
    ] = None,
    epochs: Annotated[int | None, typer.Option(help="Override the presets' epochs (quick checks).")] = None,
    samples_per_epoch: Annotated[int | None, typer.Option(help="Override the presets' samples per epoch.")] = None,
    batch_size: Annotated[int | None, typer.Option(help="Override the presets' batch size.")] = None,
    workers: Annotated[int, typer.Option(help="Processes for generation, data loading and sweeps.")] = 2,
    launcher: Annotated[
        str,
        typer.Option(
            help="local: every step in this process; submitit: the trainings, then the "
            "detections, as SLURM job arrays; submitit-local: the same jobs as local "
            "processes (--jobs at once)."
        ),
    ] = "local",
    jobs: Annotated[int, typer.Option(help="submitit-local: jobs at once.")] = 2,
    slurm_partition: Annotated[str | None, typer.Option(help="submitit: the SLURM partition.")] = None,
    slurm_gpus_per_job: Annotated[int, typer.Option(help="submitit: GPUs per job.")] = 1,
    slurm_time: Annotated[int, typer.Option(help="submitit: each job's time limit, minutes.")] = 24 * 60,
    slurm_array_parallelism: Annotated[int, typer.Option(help="submitit: jobs of an array running at once.")] = 18,
    slurm_extra: Annotated[
        list[str] | None,
        typer.Option(help="submitit: another sbatch option, key=value (repeatable), e.g. account=lt3d."),
    ] = None,
) -> None:
    """Reproduce the LT3D study: train on train, choose the filter radius and calibration on val, fuse and
    evaluate on test.
    """
    from lt3d.cli.progress import TrainProgress, count_progress, stage_progress
    from lt3d.study.definition import MIN_VAL_BOXES, REPORT
    from lt3d.study.runner import PRESETS, StudyPlan, run_study
    from lt3d.study.steps import StudyDisplay

    if preset not in PRESETS:
        raise LT3DError(f"reproduce: --preset must be tiny, small or full, got '{preset}'")
    check_ranges(
        {
            "--scenes": (scenes, 1),
            "--samples-per-scene": (samples_per_scene, 1),
            "--workers": (workers, 0),
            "--epochs": (epochs, 1),
            "--samples-per-epoch": (samples_per_epoch, 1),
            "--batch-size": (batch_size, 1),
        }
    )
    if not (tail_boost > 0 and math.isfinite(tail_boost)):
        raise LT3DError(f"--tail-boost must be a finite number > 0, got {tail_boost}")
    train_seeds = _seed_list(seeds, seed)
    launch = _launcher(
        launcher, output, jobs, slurm_partition, slurm_gpus_per_job, slurm_time, slurm_array_parallelism, slurm_extra
    )
    settings = (
        ("train.epochs", epochs),
        ("train.samples_per_epoch", samples_per_epoch),
        ("train.batch_size", batch_size),
    )
    plan = StudyPlan(
        output,
        preset=preset,
        seeds=tuple(train_seeds),
        seed_folders=seeds is not None,  # one seed keeps the layout of a single study
        dataroot=dataroot,
        scenes=scenes,
        samples_per_scene=samples_per_scene,
        world_seed=seed,
        tail_boost=tail_boost,
        train_settings=tuple((key, value) for key, value in settings if value is not None),
        workers=workers,
    )
    with stage_progress("reproduce", total=plan.step_count(jobs=launch is not None)) as say:
        outcome = run_study(plan, StudyDisplay(say, TrainProgress, count_progress), launch)
    counts = outcome.counts
    typer.echo(
        f"{REPORT} GT boxes per class (after the zero-point filter): "
        + ", ".join(f"{c} {n}" for c, n in counts.items())
    )
    thin = [c for c, n in counts.items() if n < MIN_VAL_BOXES]
    if thin:
        typer.echo(
            f"warning: {len(thin)} class(es) have fewer than {MIN_VAL_BOXES} {REPORT} boxes ({', '.join(thin)}): "
            "their AP is noise; use more --scenes or a lower --tail-boost",
            err=True,
        )
    typer.echo(outcome.markdown)
    written = (
        "table.md, table.csv, table.png, gaps.md, gaps.csv, commands.sh and seed<N>/ for each seed"
        if seeds is not None
        else "table.md, table.csv, confusion_centerpoint_vs_fcos3d.png, ap_vs_distance.png and commands.sh"
    )
    typer.echo(f"wrote {written} to {output} ({outcome.minutes:.1f} min)")

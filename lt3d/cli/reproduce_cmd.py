"""``lt3d-fuse reproduce``: the LT3D study (the paper's Table 1 / 3 rows) on a generated world.

One command that makes the world, exports its GT, trains the six detectors it needs on train,
detects on val and test, chooses the filter radius and calibrates late fusion on val, fuses on
test and evaluates every row there (the held-out protocol: nothing is chosen on test). Every
step is an ``lt3d-fuse`` command line, run in-process and written to ``commands.sh``; a step
whose output exists is skipped, so re-running resumes (an interrupted training resumes from
its ``last.pt``).
"""

import json
import math
import shlex
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer

from lt3d.cli.app import app
from lt3d.errors import LT3DError
from lt3d.options import check_ranges, check_seeds
from lt3d.study.definition import (
    BASES,
    DIST_EDGES_M,
    ENSEMBLE,
    GROUPS,
    MIN_VAL_BOXES,
    REPORT,
    SCENE_BOOTSTRAP,
    TRAIN_DETECTIONS,
    TRAININGS,
    TUNE,
)
from lt3d.study.plots import write_plots
from lt3d.study.tables import (
    method_label,
    scenes_agree,
    summary_row,
    val_counts,
    write_gap_table,
    write_seed_table,
    write_table,
)


class Study:
    """Runs and records the study's commands under one folder."""

    def __init__(self, out: Path, say):
        self.out, self.say = out, say
        self.commands: list[str] = []
        self.log = out / "commands.sh"

    def flush(self) -> None:
        self.log.write_text(
            "#!/bin/sh\n# The commands `lt3d-fuse reproduce` ran, in order (this run).\nset -e\n"
            + "\n".join(self.commands)
            + "\n"
        )

    def record_jobs(self, steps, submitted) -> None:
        """A batch of job steps: those ``submitted`` marked as jobs (each job's folder has its log),
        the others as done already.
        """
        names = {step.name for step in submitted}
        for step in steps:
            mark = f"as a job (jobs/{step.name}/)" if step.name in names else "done already"
            self.commands.append(f"# {mark}: {step.command_line}")
        self.flush()

    def run(self, argv: Sequence[str | Path | int | float], done: Path | None, what: str) -> None:
        """Run ``lt3d-fuse argv`` unless ``done`` exists (then it is recorded as skipped)."""
        from lt3d.cli import main

        line = "lt3d-fuse " + " ".join(shlex.quote(str(a)) for a in argv)
        if done is not None and done.exists():
            self.commands.append(f"# done already: {line}")
            return
        self.say(what)
        self.commands.append(line)
        self.flush()
        try:
            main([str(a) for a in argv])
        except SystemExit as exc:
            if exc.code in (130, 143):  # interrupted (Ctrl-C, SIGTERM): the step said so; exit as it did
                raise
            if exc.code:
                raise LT3DError(f"reproduce: step failed ({what}): {line}") from None


def _study_rows(
    study: Study, world: Path, gts: dict[str, Path], out: Path, preset: str, seed: int, workers: int, train_extra: list
) -> tuple[list[tuple[str, str, Path]], dict[str, dict], dict[str, dict]]:
    """Train, detect, tune on TUNE, fuse and evaluate on REPORT, all with training seed ``seed``
    under ``out``; returns the rows as (method, its tuned detail, table), each method's report,
    and each BASES row's paired scene-bootstrap difference to its base (``_scene_gaps``).
    """
    det = out / "detections"
    for step in _training_steps(world, out, preset, seed, workers, train_extra):
        study.run(list(step.argv), step.done, step.what)
        _mark_trained(step)
    for step in _detection_steps(world, out, workers):
        study.run(list(step.argv), step.done, step.what)
    fused, sweeps = out / "fused", out / "sweep"
    radii = {}
    for lidar in ("pointpillars_hier", "centerpoint_hier"):
        study.run(
            [
                "sweep",
                "--lidar",
                det / f"{lidar}_{TUNE}.parquet",
                "--rgb",
                det / f"fcos3d_{TUNE}.parquet",
                "--gt",
                gts[TUNE],
                "--preset",
                "nuscenes-lt3d",
                "--radii",
                "1,2,4,8,16",
                "-o",
                sweeps / lidar,
                "--workers",
                workers,
                "-q",
            ],
            sweeps / lidar / "sweep.json",
            f"sweeping the filter radius on {TUNE} ({lidar})",
        )
        best = json.loads((sweeps / lidar / "sweep.json").read_text())["best_radius_overall"]
        radii[lidar] = 8.0 if best is None else float(best)
        study.run(
            [
                "filter",
                "--lidar",
                det / f"{lidar}_{REPORT}.parquet",
                "--rgb",
                det / f"fcos3d_{REPORT}.parquet",
                "--preset",
                "nuscenes-lt3d",
                "--radius",
                radii[lidar],
                "-o",
                fused / f"{lidar}_filter.parquet",
                "-q",
            ],
            fused / f"{lidar}_filter.parquet",
            f"filtering {lidar} on {REPORT}",
        )
    cams = gts[REPORT] / "cameras.parquet"
    cp = det / f"centerpoint_hier_{REPORT}.parquet"
    b2d_report, b2d_tune = det / f"centernet2_{REPORT}.parquet", det / f"centernet2_{TUNE}.parquet"
    study.run(
        [
            "rescore",
            "--lidar",
            cp,
            "--boxes2d",
            b2d_report,
            "--cameras",
            cams,
            "-o",
            fused / "cp_rescore.parquet",
            "-q",
        ],
        fused / "cp_rescore.parquet",
        f"rescoring CenterPoint on {REPORT}",
    )
    study.run(
        [
            "rescore",
            "--lidar",
            fused / "centerpoint_hier_filter.parquet",
            "--boxes2d",
            b2d_report,
            "--cameras",
            cams,
            "-o",
            fused / "cp_filter_rescore.parquet",
            "-q",
        ],
        fused / "cp_filter_rescore.parquet",
        f"filter + rescore on {REPORT}",
    )
    study.run(
        [
            "calibrate",
            "--lidar",
            det / f"centerpoint_hier_{TUNE}.parquet",
            "--boxes2d",
            b2d_tune,
            "--cameras",
            gts[TUNE] / "cameras.parquet",
            "--gt",
            gts[TUNE],
            "-o",
            out / "latefusion_calib.json",
            "-q",
        ],
        out / "latefusion_calib.json",
        f"calibrating late fusion on {TUNE}",
    )
    study.run(
        [
            "latefuse",
            "--lidar",
            cp,
            "--boxes2d",
            b2d_report,
            "--cameras",
            cams,
            "--calibration",
            out / "latefusion_calib.json",
            "-o",
            fused / "cp_latefusion.parquet",
            "-q",
        ],
        fused / "cp_latefusion.parquet",
        f"late fusion on {REPORT}",
    )
    study.run(
        [
            "calibrate",
            "--lidar",
            det / f"centerpoint_hier_{TUNE}.parquet",
            "--boxes2d",
            b2d_tune,
            "--cameras",
            gts[TUNE] / "cameras.parquet",
            "--gt",
            gts[TUNE],
            "--preset",
            "lt3d-lf-ijcv",
            "-o",
            out / "latefusion_ijcv_calib.json",
            "-q",
        ],
        out / "latefusion_ijcv_calib.json",
        f"calibrating the IJCV late-fusion rule on {TUNE}",
    )
    study.run(
        [
            "latefuse",
            "--lidar",
            cp,
            "--boxes2d",
            b2d_report,
            "--cameras",
            cams,
            "--calibration",
            out / "latefusion_ijcv_calib.json",
            "-o",
            fused / "cp_latefusion_ijcv.parquet",
            "-q",
        ],
        fused / "cp_latefusion_ijcv.parquet",
        f"IJCV late fusion on {REPORT}",
    )
    study.run(
        [
            "ensemble",
            cp,
            det / f"pointpillars_hier_{REPORT}.parquet",
            *ENSEMBLE,
            "-o",
            fused / "cp_pp_ensemble.parquet",
            "-q",
        ],
        fused / "cp_pp_ensemble.parquet",
        f"ensembling CenterPoint and PointPillars on {REPORT}",
    )
    # (method, the setting chosen on TUNE or "", table): the method names stay the same over
    # seeds, so the seeds' rows can be averaged; the chosen radius may differ per seed.
    rows = [
        ("FCOS3D", "", det / f"fcos3d_{REPORT}.parquet"),
        ("PointPillars", "", det / f"pointpillars_{REPORT}.parquet"),
        ("PointPillars + hierarchy", "", det / f"pointpillars_hier_{REPORT}.parquet"),
        (
            "PointPillars + hierarchy + filter",
            f"{radii['pointpillars_hier']:g} m",
            fused / "pointpillars_hier_filter.parquet",
        ),
        ("CenterPoint", "", det / f"centerpoint_{REPORT}.parquet"),
        ("CenterPoint + hierarchy", "", cp),
        (
            "CenterPoint + hierarchy + filter",
            f"{radii['centerpoint_hier']:g} m",
            fused / "centerpoint_hier_filter.parquet",
        ),
        ("CenterPoint + hierarchy + rescore", "", fused / "cp_rescore.parquet"),
        ("CenterPoint + hierarchy + filter + rescore", "", fused / "cp_filter_rescore.parquet"),
        ("CenterPoint + hierarchy + late fusion", f"calibrated on {TUNE}", fused / "cp_latefusion.parquet"),
        ("CenterPoint + hierarchy + IJCV late fusion", f"calibrated on {TUNE}", fused / "cp_latefusion_ijcv.parquet"),
        ("CenterPoint + hierarchy ⊕ PointPillars + hierarchy", "WBF", fused / "cp_pp_ensemble.parquet"),
    ]
    reports = {}
    for i, (method, _, table) in enumerate(rows):
        ev = out / "eval" / f"{i:02d}_{table.stem}"
        study.run(
            [
                "eval",
                "--gt",
                gts[REPORT],
                "--pred",
                table,
                "--protocol",
                "nuscenes-lt3d",
                "--ranges",
                DIST_EDGES_M,
                "-o",
                ev,
                "-q",
            ],
            ev / "metrics_summary.json",
            f"evaluating {method}",
        )
        reports[method] = json.loads((ev / "metrics_summary.json").read_text())
    return rows, reports, _scene_gaps(study, gts, out, {method: table for method, _, table in rows})


def _training_steps(world: Path, out: Path, preset: str, seed: int, workers: int, train_extra: list) -> list:
    """The six trainings of one seed as steps (done: the run's done.json, which the study writes)."""
    from lt3d.study.launchers import Step

    steps = []
    for name, (detector, flags) in TRAININGS.items():
        run = out / "runs" / name
        resume = ["--resume"] if (run / "last.pt").is_file() else []
        argv = [
            "train",
            detector,
            "--dataroot",
            world,
            "--split",
            "train",
            "-o",
            run,
            "--preset",
            preset,
            "--seed",
            seed,
            "--workers",
            workers,
            *flags,
            *train_extra,
            *resume,
        ]
        steps.append(
            Step(
                tuple(map(str, argv)),
                run / "done.json",
                f"training {name} ({preset}, seed {seed})",
                _job_name(out, f"train-{name}"),
                resume_from=run / "last.pt",
            )
        )
    return steps


def _job_name(out: Path, step: str) -> str:
    """A step's job folder name: ``seed1-train-fcos3d`` in a seed's folder, ``train-fcos3d`` in a
    single study's.
    """
    return f"{out.name}-{step}" if out.name.startswith("seed") else step


def _mark_trained(step) -> None:
    """The run's done.json: the training finished (a later study skips it)."""
    from lt3d.files import write_text

    argv = list(step.argv)
    write_text(
        step.done,
        json.dumps(
            {
                "detector": argv[1],
                "preset": argv[argv.index("--preset") + 1],
                "seed": int(argv[argv.index("--seed") + 1]),
            }
        ),
    )


def _detection_steps(world: Path, out: Path, workers: int) -> list:
    """Each training's detections on test (and on val for the runs a later step tunes with)."""
    from lt3d.study.launchers import Step

    det, steps = out / "detections", []
    for name, (detector, _) in TRAININGS.items():
        for split in (TUNE, REPORT) if name in TRAIN_DETECTIONS else (REPORT,):
            table = det / f"{name}_{split}.parquet"
            argv = [
                "detect",
                detector,
                "--checkpoint",
                out / "runs" / name / "last.pt",
                "--dataroot",
                world,
                "--split",
                split,
                "-o",
                table,
                "--workers",
                workers,
            ]
            steps.append(
                Step(
                    tuple(map(str, argv)),
                    table,
                    f"detecting with {name} on {split}",
                    _job_name(out, f"detect-{name}-{split}"),
                )
            )
    return steps


def _scene_gaps(study: Study, gts: dict[str, Path], out: Path, tables: dict[str, Path]) -> dict[str, dict]:
    """Method -> "<group>@<level>" -> {delta, lo, hi, p_better}: each BASES row minus its base on
    REPORT, paired over the same scene draws (one ``lt3d-fuse compare`` per pair).
    """
    gaps = {}
    for i, (method, base) in enumerate(BASES.items()):
        folder = out / "compare" / f"{i:02d}"
        study.run(
            [
                "compare",
                "--gt",
                gts[REPORT],
                "--pred",
                tables[base],
                "--pred",
                tables[method],
                "--names",
                "base,row",
                "--protocol",
                "nuscenes-lt3d",
                "--bootstrap",
                SCENE_BOOTSTRAP,
                "--seed",
                0,
                "--no-plots",
                "-q",
                "-o",
                folder,
            ],
            folder / "compare.json",
            f"scene bootstrap of {method} against {base}",
        )
        deltas = json.loads((folder / "compare.json").read_text())["deltas"]["row"]
        gaps[method] = {
            f"{g}@{lvl}": (deltas if lvl == "0" else deltas["lca"][lvl])["groups"][g]
            for g in GROUPS
            for lvl in ("0", "1")
        }
    return gaps


def _seed_ensemble(study: Study, output: Path, gts: dict[str, Path], seeds: list[int]) -> str:
    """The training seeds' CenterPoint + hierarchy tables ensembled (WBF) on REPORT, scored with its
    scene-bootstrap interval and compared, paired over the same scene draws, with each seed's own
    table; ensemble.md says what the ensemble adds. Returns that Markdown.
    """
    from lt3d.eval.numbers import format_ap
    from lt3d.eval.seed_stats import Spread
    from lt3d.files import write_text

    tables = [output / f"seed{s}" / "detections" / f"centerpoint_hier_{REPORT}.parquet" for s in seeds]
    fused = output / "ensemble" / f"centerpoint_hier_seeds_{REPORT}.parquet"
    study.run(
        ["ensemble", *tables, *ENSEMBLE, "-o", fused, "-q"],
        fused,
        f"ensembling the {len(seeds)} seeds' CenterPoint + hierarchy on {REPORT}",
    )
    ev = output / "ensemble" / "eval"
    study.run(
        [
            "eval",
            "--gt",
            gts[REPORT],
            "--pred",
            fused,
            "--protocol",
            "nuscenes-lt3d",
            "--bootstrap",
            SCENE_BOOTSTRAP,
            "--seed",
            0,
            "--no-plots",
            "-q",
            "-o",
            ev,
        ],
        ev / "metrics_summary.json",
        "evaluating the seed ensemble",
    )
    report = json.loads((ev / "metrics_summary.json").read_text())
    gaps = {}
    for s, table in zip(seeds, tables):
        folder = output / "ensemble" / f"compare_seed{s}"
        study.run(
            [
                "compare",
                "--gt",
                gts[REPORT],
                "--pred",
                table,
                "--pred",
                fused,
                "--names",
                "seed,ensemble",
                "--protocol",
                "nuscenes-lt3d",
                "--bootstrap",
                SCENE_BOOTSTRAP,
                "--seed",
                0,
                "--no-plots",
                "-q",
                "-o",
                folder,
            ],
            folder / "compare.json",
            f"scene bootstrap of the seed ensemble against seed {s}",
        )
        gaps[s] = json.loads((folder / "compare.json").read_text())["deltas"]["ensemble"]["groups"]
    row = summary_row(report)
    boot = report["bootstrap"]["groups"]
    lines = [
        "| method | " + " | ".join(f"{g} (LCA 0) [95 % CI]" for g in GROUPS) + " |",
        "|" + "---|" * (len(GROUPS) + 1),
    ]
    lines.append(
        f"| CenterPoint + hierarchy, seeds {', '.join(map(str, seeds))} ensembled (WBF) | "
        + " | ".join(f"{row[f'{g}@0']:.1f} [{100 * boot[g]['lo']:.1f}, {100 * boot[g]['hi']:.1f}]" for g in GROUPS)
        + " |"
    )
    cells = []
    for g in GROUPS:
        gain = Spread.of([100 * gaps[s][g]["delta"] for s in seeds])
        excl = scenes_agree([gaps[s][g] for s in seeds], gain.mean)
        cells.append(f"{gain.mean:+.1f} ± {format_ap(gain.sd, 1)} (scenes {excl}/{len(seeds)})")
    lines.append("| minus each seed's own table | " + " | ".join(cells) + " |")
    md = (
        "\n".join(lines) + f"\n\nThe {len(seeds)} training seeds' CenterPoint + hierarchy tables on {REPORT} fused by "
        "`lt3d-fuse ensemble` (weighted boxes fusion, rotated BEV IoU 0.55): one table, so its interval is the "
        f"{SCENE_BOOTSTRAP}-draw scene bootstrap (`eval --bootstrap`), and its gain is the ensemble minus each seed's "
        'own table, mean ± sd over the seeds in mAP points; "scenes k/n": in k seeds the paired scene-bootstrap '
        "95 % interval of that gain excludes 0 on the same side.\n"
    )
    write_text(output / "ensemble.md", md)
    return md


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
):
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
    from lt3d.cli.progress import stage_progress

    if preset not in ("tiny", "small", "full"):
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
    output.mkdir(parents=True, exist_ok=True)
    start = time.time()
    train_extra = [
        *(["--epochs", epochs] if epochs is not None else []),
        *(["--samples-per-epoch", samples_per_epoch] if samples_per_epoch is not None else []),
        *(["--batch-size", batch_size] if batch_size is not None else []),
    ]
    # world + 2 GT; per seed: train + val detect per run, train detects, 2 sweeps + 2 filters + 7 fusion steps,
    # 12 evals, the paired scene bootstraps, the table; with several seeds, the seed ensemble (3 + a compare a seed)
    steps = 3 + len(train_seeds) * (2 * len(TRAININGS) + len(TRAIN_DETECTIONS) + 11 + 13 + len(BASES))
    steps += 2 + len(train_seeds) if len(train_seeds) > 1 else 0
    steps += 2 if launcher != "local" else 0  # the two job batches
    with stage_progress("reproduce", total=steps) as say:
        study = Study(output, say)
        world = dataroot or output / "world"
        if dataroot is None:
            study.run(
                [
                    "synth",
                    "-o",
                    world,
                    "--scenes",
                    scenes,
                    "--samples-per-scene",
                    samples_per_scene,
                    "--seed",
                    seed,
                    "--sweeps",
                    3,
                    "--image-scale",
                    0.25,
                    "--tail-boost",
                    tail_boost,
                    "--workers",
                    workers,
                ],
                world / "splits.json",
                "generating the world",
            )
        gts = {s: output / f"gt_{s}" for s in (TUNE, REPORT)}
        for split, gt in gts.items():
            study.run(["gt", "--dataroot", world, "--split", split, "-o", gt], gt / "gt.parquet", f"GT of {split}")
        counts = val_counts(gts[REPORT])
        if launch is not None:  # the long steps of every seed as jobs: all trainings, then all detections
            launch.say = say
            outs = [output if seeds is None else output / f"seed{s}" for s in train_seeds]
            trainings = [
                st
                for s, out in zip(train_seeds, outs)
                for st in _training_steps(world, out, preset, s, workers, train_extra)
            ]
            trained = launch.run(trainings, "the trainings", succeeded=_mark_trained)
            detections = [st for out in outs for st in _detection_steps(world, out, workers)]
            detected = launch.run(detections, "the detections")
            study.record_jobs([*trainings, *detections], [*trained, *detected])
        per_seed: dict = {}
        details: dict = {}
        scene_gaps: dict = {}
        for train_seed in train_seeds:
            # One seed keeps the layout of a single study; several put each seed's runs in seed<N>/.
            out = output if seeds is None else output / f"seed{train_seed}"
            rows, reports, scene_gaps[train_seed] = _study_rows(
                study, world, gts, out, preset, train_seed, workers, train_extra
            )
            say("writing the table and the plots")
            study.flush()
            per_seed[train_seed] = {method: summary_row(summary) for method, summary in reports.items()}
            for method, detail, _ in rows:
                details.setdefault(method, []).append(detail)
            md = write_table(
                out,
                {method_label(m, [d]): per_seed[train_seed][m] for m, d, _ in rows},
                (time.time() - start) / 60,
                preset,
                counts,
            )
            write_plots(out, reports)
        if seeds is not None:
            labels = {method: method_label(method, ds) for method, ds in details.items()}
            md = write_seed_table(output, per_seed, labels, (time.time() - start) / 60, preset, seed, counts)
            md += "\n" + write_gap_table(output, per_seed, labels, scene_gaps)
            if len(train_seeds) > 1:  # one seed (--seeds 0) has nothing to ensemble
                md += "\n" + _seed_ensemble(study, output, gts, train_seeds)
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
    typer.echo(md)
    written = (
        "table.md, table.csv, table.png, gaps.md, gaps.csv, commands.sh and seed<N>/ for each seed"
        if seeds is not None
        else "table.md, table.csv, confusion_centerpoint_vs_fcos3d.png, ap_vs_distance.png and commands.sh"
    )
    typer.echo(f"wrote {written} to {output} ({(time.time() - start) / 60:.1f} min)")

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
from pathlib import Path
from typing import Annotated

import typer

from lt3d.cli.app import app
from lt3d.errors import LT3DError
from lt3d.options import check_ranges, check_seeds

GROUPS = ("Many", "Medium", "Few", "All")
# A row's figures: "<group>@<LCA level>", in the tables' column order.
KEYS = tuple(f"{g}@{lvl}" for g in GROUPS for lvl in ("0", "1"))
MIN_VAL_BOXES = 5
DIST_EDGES_M = "0,10,20,30,40,50"
# Trainings: run name -> (detector, extra train flags).
TRAININGS = {
    "fcos3d": ("fcos3d", ()),
    "centernet2": ("centernet2", ()),
    "pointpillars": ("pointpillars", ("--no-hierarchy",)),
    "pointpillars_hier": ("pointpillars", ("--hierarchy",)),
    "centerpoint": ("centerpoint", ("--no-hierarchy",)),
    "centerpoint_hier": ("centerpoint", ("--hierarchy",)),
}
# The split settings are chosen on (the radius sweeps, the late-fusion calibration) and the
# held-out split every row is reported on.
TUNE, REPORT = "val", "test"
# Runs whose tuning-split detections a later step reads; the others are detected on REPORT only.
TRAIN_DETECTIONS = ("fcos3d", "centernet2", "pointpillars_hier", "centerpoint_hier")
# Each row that changes one thing, and the row it changes: over seeds, gaps.md reports the paired
# gap (same seed: the fused row holds the very boxes of its base), on which a finding rests.
BASES = {
    "PointPillars + hierarchy": "PointPillars",
    "PointPillars + hierarchy + filter": "PointPillars + hierarchy",
    "CenterPoint + hierarchy": "CenterPoint",
    "CenterPoint + hierarchy + filter": "CenterPoint + hierarchy",
    "CenterPoint + hierarchy + rescore": "CenterPoint + hierarchy",
    "CenterPoint + hierarchy + filter + rescore": "CenterPoint + hierarchy + rescore",
    "CenterPoint + hierarchy + late fusion": "CenterPoint + hierarchy",
    "CenterPoint + hierarchy + IJCV late fusion": "CenterPoint + hierarchy + late fusion",
    "CenterPoint + hierarchy ⊕ PointPillars + hierarchy": "CenterPoint + hierarchy",
}
# The ensemble rows' rule (lt3d-fuse ensemble's defaults: WBF, rotated BEV IoU 0.55, class-aware).
ENSEMBLE = ("--method", "wbf", "--iou", 0.55)
# Scene-bootstrap replicates behind each seed's paired comparison of a row with its base.
SCENE_BOOTSTRAP = 1000


class Study:
    """Runs and records the study's commands under one folder."""

    def __init__(self, out: Path, say):
        self.out, self.say, self.commands = out, say, []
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

    def run(self, argv: list[str], done: Path | None, what: str) -> None:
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


def _val_counts(gt_dir: Path) -> dict[str, int]:
    import pyarrow.parquet as pq

    from lt3d.taxonomy import load_taxonomy

    labels = pq.read_table(gt_dir / "gt.parquet", columns=["label", "num_lidar_pts", "num_radar_pts"])
    pts = labels.column("num_lidar_pts").to_numpy() + labels.column("num_radar_pts").to_numpy()
    names = [n for n, p in zip(labels.column("label").to_pylist(), pts) if p > 0]  # what the evaluator keeps
    return {c: names.count(c) for c in load_taxonomy("nuscenes-lt3d").classes}


def _row(summary: dict) -> dict[str, float]:
    groups = summary["lt3d"]["groups"]
    return {f"{g}@{lvl}": 100 * groups[g][lvl] for g in GROUPS for lvl in ("0", "1")}


def _write_table(out: Path, rows: dict[str, dict[str, float]], minutes: float, preset: str, counts: dict) -> str:
    from lt3d.eval.numbers import format_ap
    from lt3d.files import write_text

    head = "| method | " + " | ".join(f"{g} (LCA 0 / 1)" for g in GROUPS) + " |"
    lines = [head, "|" + "---|" * (len(GROUPS) + 1)]
    for name, r in rows.items():
        lines.append(
            f"| {name} | "
            + " | ".join(f"{format_ap(r[f'{g}@0'], 1)} / {format_ap(r[f'{g}@1'], 1)}" for g in GROUPS)
            + " |"
        )
    few = min(counts.values())
    md = "\n".join(lines) + (
        f"\n\nmAP % on the held-out {REPORT} split ({preset} presets); {minutes:.0f} min in all; fewest {REPORT} "
        f"boxes of a class: {few}.\n"
    )
    write_text(out / "table.md", md)
    csv = ["method," + ",".join(f"{g}_lca{lvl}" for g in GROUPS for lvl in ("0", "1"))]
    csv += [
        f"{name}," + ",".join(f"{r[f'{g}@{lvl}']:.4f}" for g in GROUPS for lvl in ("0", "1"))
        for name, r in rows.items()
    ]
    write_text(out / "table.csv", "\n".join(csv) + "\n")
    return md


def _plots(out: Path, reports: dict[str, dict]) -> None:
    """Within-superclass confusion of CenterPoint and FCOS3D side by side; AP vs distance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from lt3d.files import atomic_write_bytes

    pair = {"CenterPoint + hierarchy": reports["CenterPoint + hierarchy"], "FCOS3D": reports["FCOS3D"]}
    supers = list(next(iter(pair.values()))["lt3d"]["confusion"])
    fig, axes = plt.subplots(len(supers), 2, figsize=(11, 4.2 * len(supers)), squeeze=False)
    for col, (name, summary) in enumerate(pair.items()):
        for row, sup in enumerate(supers):
            conf = summary["lt3d"]["confusion"][sup]
            matrix = np.array(conf["matrix"], dtype=float)
            ax = axes[row, col]
            ax.imshow(np.nan_to_num(matrix, nan=0.0), vmin=0, vmax=1, cmap="viridis")
            ax.set_xticks(range(len(conf["classes"])), conf["classes"], rotation=60, fontsize=7, ha="right")
            ax.set_yticks(range(len(conf["classes"])), conf["classes"], fontsize=7)
            ax.set(title=f"{name}: {sup}", xlabel="matched GT class", ylabel="predicted class")
            for i in range(matrix.shape[0]):
                for j in range(matrix.shape[1]):
                    if np.isfinite(matrix[i, j]):
                        ax.text(
                            j,
                            i,
                            f"{matrix[i, j]:.2f}",
                            ha="center",
                            va="center",
                            fontsize=6,
                            color="white" if matrix[i, j] < 0.6 else "black",
                        )
    fig.tight_layout()
    atomic_write_bytes(out / "confusion_centerpoint_vs_fcos3d.png", lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, summary in pair.items():
        bins = summary["lt3d"]["per_range_mean_ap"]
        ax.plot(range(len(bins)), [100 * v for v in bins.values()], marker="o", label=name)
        ax.set_xticks(range(len(bins)), list(bins), fontsize=8)
    ax.set(xlabel="distance to the ego (m)", ylabel="mAP % (LCA 0, nuscenes-lt3d)", title=f"AP vs distance, {REPORT}")
    ax.legend()
    atomic_write_bytes(
        out / "ap_vs_distance.png", lambda tmp: fig.savefig(tmp, dpi=90, format="png", bbox_inches="tight")
    )
    plt.close(fig)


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
    row = _row(report)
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


def _label(method: str, details: list[str]) -> str:
    """``method (detail)``, or with several seeds whose details differ ``method (d0, d1, ...)``."""
    if not any(details):
        return method
    unique = list(dict.fromkeys(details))
    return f"{method} ({unique[0]})" if len(unique) == 1 else f"{method} ({', '.join(details)} per seed)"


def _write_seed_table(
    out: Path,
    per_seed: dict[int, dict[str, dict[str, float]]],
    labels: dict[str, str],
    minutes: float,
    preset: str,
    world_seed: int,
    counts: dict,
) -> str:
    """table.md / table.csv of mean ± sd (sample sd, n - 1) over the seeds' rows, and table.png."""
    from lt3d.eval.numbers import format_ap
    from lt3d.eval.seed_stats import Spread
    from lt3d.files import write_text

    seeds = list(per_seed)

    def stats(method: str, key: str) -> tuple[float, float]:
        spread = Spread.of([per_seed[s][method][key] for s in seeds])
        return spread.mean, spread.sd

    def cell(method: str, key: str) -> str:
        mean, sd = stats(method, key)
        return "n/a" if mean != mean else f"{format_ap(mean, 1)} ± {format_ap(sd, 1)}"

    lines = [
        "| method | " + " | ".join(f"{g} (LCA 0 / 1)" for g in GROUPS) + " | All (LCA 0) per seed |",
        "|" + "---|" * (len(GROUPS) + 2),
    ]
    for method, label in labels.items():
        per = ", ".join(format_ap(per_seed[s][method]["All@0"], 1) for s in seeds)
        lines.append(
            f"| {label} | "
            + " | ".join(f"{cell(method, f'{g}@0')} / {cell(method, f'{g}@1')}" for g in GROUPS)
            + f" | {per} |"
        )
    few = min(counts.values())
    md = "\n".join(lines) + (
        f"\n\nmAP % on the held-out {REPORT} split ({preset} presets), mean ± sd over training seeds "
        f"{', '.join(map(str, seeds))} (one world, seed {world_seed}); {minutes:.0f} min in all; fewest {REPORT} "
        f"boxes of a class: {few}. Each seed's own table: seed<N>/table.md.\n"
    )
    write_text(out / "table.md", md)
    csv = ["method," + ",".join(f"{k.replace('@', '_lca')}_{m}" for k in KEYS for m in ("mean", "sd"))]
    csv += [f"{method}," + ",".join(f"{v:.4f}" for k in KEYS for v in stats(method, k)) for method in labels]
    write_text(out / "table.csv", "\n".join(csv) + "\n")
    _seed_bars(out, {labels[m]: [stats(m, f"{g}@0") for g in GROUPS] for m in labels}, seeds)
    return md


def scenes_agree(intervals: list[dict[str, float]], mean_gap: float) -> int:
    """How many seeds' paired scene-bootstrap intervals exclude 0 on the side of ``mean_gap``."""
    if mean_gap != mean_gap or mean_gap == 0:
        return 0
    return sum((d["lo"] > 0) if mean_gap > 0 else (d["hi"] < 0) for d in intervals)


def _write_gap_table(
    out: Path,
    per_seed: dict[int, dict[str, dict[str, float]]],
    labels: dict[str, str],
    scene_gaps: dict[int, dict[str, dict]],
) -> str:
    """gaps.md / gaps.csv: each BASES row minus its base, seed by seed, at LCA 0 and 1 per group:
    mean ± sd of the paired gaps in mAP points, how many seeds go up / down, whether the gap is
    called over seeds (``PairedGap.called``), and in how many seeds the paired scene-bootstrap
    interval excludes 0 on the same side (called over scenes when all do); gaps_scenes.csv holds
    each seed's scene-bootstrap difference and interval.
    """
    from lt3d.eval.numbers import format_ap
    from lt3d.eval.seed_stats import PairedGap
    from lt3d.files import write_text

    seeds = list(per_seed)

    pairs = [m for m in labels if m in BASES]
    gaps = {
        (m, k): PairedGap.of([per_seed[s][m][k] for s in seeds], [per_seed[s][BASES[m]][k] for s in seeds])
        for m in pairs
        for k in KEYS
    }
    agree = {
        (m, k): scenes_agree([scene_gaps[s][m][k] for s in seeds], gaps[m, k].spread.mean) for m in pairs for k in KEYS
    }

    def cell(m: str, k: str) -> str:
        g = gaps[m, k]
        s = g.spread
        if s.mean != s.mean:
            return "n/a"
        text = f"{s.mean:+.1f} ± {format_ap(s.sd, 1)} ({g.up}↑ {g.down}↓; scenes {agree[m, k]}/{len(seeds)})"
        both = g.called and agree[m, k] == len(seeds)
        return f"**{text}**{' ✓' if both else ''}" if g.called else text

    lines = ["| change | from | " + " | ".join(f"{g} (LCA 0)" for g in GROUPS) + " |", "|" + "---|" * (len(GROUPS) + 2)]
    for m in pairs:
        lines.append(f"| {labels[m]} | {labels[BASES[m]]} | " + " | ".join(cell(m, f"{g}@0") for g in GROUPS) + " |")
    md = "\n".join(lines) + (
        f"\n\nPaired gaps in mAP points (a row minus the row it changes, seed by seed: training seeds "
        f"{', '.join(map(str, seeds))}), mean ± sd over the seeds, and how many seeds go up (↑) or down (↓). "
        "**Bold**: called a finding over training seeds (every seed moves the same way and |mean| > sd); the rest "
        f'are not. "scenes k/n": in k of the n seeds the paired {SCENE_BOOTSTRAP}-draw scene-bootstrap 95 % '
        "interval of the gap excludes 0 on the same side (`lt3d-fuse compare` on the report split); ✓: called "
        "over both sources of variation, seeds and scenes. LCA 1 in gaps.csv; each seed's interval in "
        "gaps_scenes.csv.\n"
    )
    write_text(out / "gaps.md", md)
    csv = [
        "method,base,"
        + ",".join(
            f"{k.replace('@', '_lca')}_{c}"
            for k in KEYS
            for c in ("mean", "sd", "up", "down", "called", "scenes_agree")
        )
    ]
    for m in pairs:
        cells = []
        for k in KEYS:
            g = gaps[m, k]
            cells += [
                f"{g.spread.mean:.4f}",
                f"{g.spread.sd:.4f}",
                str(g.up),
                str(g.down),
                str(int(g.called)),
                str(agree[m, k]),
            ]
        csv.append(f"{m},{BASES[m]}," + ",".join(cells))
    write_text(out / "gaps.csv", "\n".join(csv) + "\n")
    scenes = ["method,base,seed,key,delta,lo,hi,p_better"]
    for m in pairs:
        for s in seeds:
            for k in KEYS:
                d = scene_gaps[s][m][k]
                scenes.append(
                    f"{m},{BASES[m]},{s},{k},{d['delta']:.4f},{d['lo']:.4f},{d['hi']:.4f},{d['p_better']:.4f}"
                )
    write_text(out / "gaps_scenes.csv", "\n".join(scenes) + "\n")
    return md


def _seed_bars(out: Path, rows: dict[str, list[tuple[float, float]]], seeds: list[int]) -> None:
    """table.png: each method's mAP % at LCA 0 per group, bars at the mean, whiskers ± 1 sd."""
    import numpy as np

    from lt3d.plotting import PlotStyle, pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(11, 4.5))
    width = 0.8 / len(GROUPS)
    x = np.arange(len(rows))
    for j, group in enumerate(GROUPS):
        means = np.array([r[j][0] for r in rows.values()])
        sds = np.array([r[j][1] for r in rows.values()])
        ax.bar(
            x + (j - (len(GROUPS) - 1) / 2) * width,
            np.nan_to_num(means),
            width,
            yerr=np.nan_to_num(sds),
            capsize=2,
            label=group,
        )
    ax.set_xticks(x, list(rows), rotation=30, ha="right", fontsize=7)
    ax.set(ylabel="mAP % (LCA 0)", title=f"the study on {REPORT}: mean ± sd over seeds {', '.join(map(str, seeds))}")
    ax.legend(fontsize=8)
    save_figure(fig, out / "table.png", PlotStyle(dpi=90))  # the study's other figures' resolution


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
        counts = _val_counts(gts[REPORT])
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
        per_seed, details, scene_gaps = {}, {}, {}
        for train_seed in train_seeds:
            # One seed keeps the layout of a single study; several put each seed's runs in seed<N>/.
            out = output if seeds is None else output / f"seed{train_seed}"
            rows, reports, scene_gaps[train_seed] = _study_rows(
                study, world, gts, out, preset, train_seed, workers, train_extra
            )
            say("writing the table and the plots")
            study.flush()
            per_seed[train_seed] = {method: _row(summary) for method, summary in reports.items()}
            for method, detail, _ in rows:
                details.setdefault(method, []).append(detail)
            md = _write_table(
                out,
                {_label(m, [d]): per_seed[train_seed][m] for m, d, _ in rows},
                (time.time() - start) / 60,
                preset,
                counts,
            )
            _plots(out, reports)
        if seeds is not None:
            labels = {method: _label(method, ds) for method, ds in details.items()}
            md = _write_seed_table(output, per_seed, labels, (time.time() - start) / 60, preset, seed, counts)
            md += "\n" + _write_gap_table(output, per_seed, labels, scene_gaps)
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

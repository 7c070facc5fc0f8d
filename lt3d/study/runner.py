"""Running the study: its steps in order, each skipped when its output exists (so a re-run
resumes; an interrupted training resumes from its ``last.pt``), the long ones optionally as jobs
(``lt3d.study.launchers``), and the tables and figures written from the reports.

``run_study(plan)`` trains the six detectors on train, detects on val and test, chooses the filter
radius and calibrates late fusion on val, fuses on test and evaluates every row there (the
held-out protocol: nothing is chosen on test); over several training seeds, it adds the mean ±
sd table, the paired gaps and the seed ensemble. ``commands.sh`` in the study folder lists, in
order, the ``lt3d-fuse`` command line that does each step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError
from lt3d.study.definition import (
    BASES,
    DIST_EDGES_M,
    FALLBACK_RADIUS_M,
    KEYS,
    REPORT,
    SCENE_BOOTSTRAP,
    SWEEP_RADII_M,
    TRAIN_DETECTIONS,
    TRAININGS,
    TUNE,
)
from lt3d.study.launchers import command_line
from lt3d.study.steps import (
    Calibrate,
    Compare,
    Detect,
    EnsembleTables,
    Evaluate,
    ExportGT,
    Fuse,
    MakeWorld,
    StudyDisplay,
    StudyStep,
    Sweep,
    Train,
)

PRESETS = ("tiny", "small", "full")


@dataclass(frozen=True)
class StudyPlan:
    """What a study runs.

    Attributes:
        output: the study folder (re-running resumes it).
        preset: the detectors' presets: tiny (CPU, minutes a model), small (about an hour each) or
            full (the published settings).
        seeds: the training seeds; each seed trains its own six runs on the one world.
        seed_folders: each seed's runs and table in ``seed<N>/`` and the table over seeds at the
            top (False: one seed in the study folder itself).
        dataroot: a nuScenes-format dataroot; None: the study generates its world in ``world/``
            (``scenes`` of ``samples_per_scene`` keyframes, seed ``world_seed``, class-frequency
            exponent ``tail_boost``).
        train_settings: config fields set on every training's preset (e.g. ``("train.epochs", 1)``).
        workers: processes for generation, data loading and sweeps.
    """

    output: Path
    preset: str = "tiny"
    seeds: tuple[int, ...] = (0,)
    seed_folders: bool = False
    dataroot: Path | None = None
    scenes: int = 40
    samples_per_scene: int = 20
    world_seed: int = 0
    tail_boost: float = 0.5
    train_settings: tuple[tuple[str, Any], ...] = ()
    workers: int = 2

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise LT3DError(f"study: `preset` must be {', '.join(PRESETS[:-1])} or {PRESETS[-1]}, got '{self.preset}'")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise LT3DError(f"study: `seeds` must be distinct integers >= 0, got {list(self.seeds)}")
        if len(self.seeds) > 1 and not self.seed_folders:
            raise LT3DError("study: several `seeds` need `seed_folders=True` (each seed's runs in seed<N>/)")

    @property
    def world(self) -> Path:
        return self.dataroot or self.output / "world"

    def seed_dir(self, seed: int) -> Path:
        return self.output / f"seed{seed}" if self.seed_folders else self.output

    def step_count(self, jobs: bool = False) -> int:
        """The progress lines a run says: the world and 2 GT; per seed the trainings, the detections,
        2 sweeps + 2 filters + 7 fusion steps, 12 evaluations, the paired comparisons and the table;
        with several seeds the seed ensemble (3 + a comparison a seed); with jobs, the two batches.
        """
        per_seed = 2 * len(TRAININGS) + len(TRAIN_DETECTIONS) + 11 + 13 + len(BASES)
        steps = 3 + len(self.seeds) * per_seed
        steps += 2 + len(self.seeds) if len(self.seeds) > 1 else 0
        return steps + (2 if jobs else 0)


@dataclass(frozen=True)
class StudyOutcome:
    """What a study wrote: its table (Markdown, as in table.md, with the gaps and the ensemble over
    seeds), the REPORT split's GT boxes per class, and the minutes it took.
    """

    markdown: str
    counts: dict[str, int]
    minutes: float


class Study:
    """Runs steps under one folder, skipping those done, and records their command lines."""

    def __init__(self, out: Path, display: StudyDisplay | None = None) -> None:
        self.out = out
        self.display = display or StudyDisplay()
        self.commands: list[str] = []
        self.log = out / "commands.sh"
        self.made: set[Path] = set()  # the outputs this run made (its steps, its jobs)
        self.found: set[Path] = set()  # the outputs an earlier run of the study had made

    @property
    def done_before(self) -> int:
        """How many steps an earlier run had done (each once, however often this run meets it)."""
        return len(self.found)

    def flush(self) -> None:
        from lt3d.files import write_text

        write_text(
            self.log,
            "#!/bin/sh\n# The lt3d-fuse command line of each step `lt3d-fuse reproduce` took, in order (this run).\n"
            "set -e\n" + "\n".join(self.commands) + "\n",
        )

    def run(self, step: StudyStep) -> None:
        """Run ``step`` unless its output exists (then it is recorded as done already). A step's
        error is raised as the study's, naming the step.
        """
        line = command_line(step.argv())
        if step.done.exists():
            self.commands.append(f"# done already: {line}")
            if step.done not in self.made:  # not this run's own job's: an earlier run's
                self.found.add(step.done)
            return
        self.display.say(step.what)
        self.commands.append(line)
        self.flush()
        try:
            step.run(self.display)
        except LT3DError as exc:
            raise LT3DError(f"study step failed ({step.what}): {exc.problems[0]}", exc.problems[1:] or None) from None
        self.made.add(step.done)

    def record_jobs(self, steps: list[Any], submitted: list[Any]) -> None:
        """A batch of job steps: those ``submitted`` marked as jobs (each job's folder has its log),
        the others as done already.
        """
        names = {job.name for job in submitted}
        for step in steps:
            mark = f"as a job (jobs/{step.name}/)" if step.name in names else "done already"
            (self.made if step.name in names else self.found).add(step.done)
            self.commands.append(f"# {mark}: {step.command_line}")
        self.flush()


def training_steps(plan: StudyPlan, seed: int) -> list[Train]:
    """One seed's six trainings."""
    out = plan.seed_dir(seed)
    return [
        Train(
            detector,
            plan.world,
            out / "runs" / name,
            plan.preset,
            seed,
            plan.workers,
            settings=(*settings, *plan.train_settings),
            what=f"training {name} ({plan.preset}, seed {seed})",
            job_name=_job_name(plan, seed, f"train-{name}"),
        )
        for name, (detector, settings) in TRAININGS.items()
    ]


def detection_steps(plan: StudyPlan, seed: int) -> list[Detect]:
    """Each of one seed's trainings detecting on REPORT (and on TUNE for the runs a later step tunes with)."""
    out = plan.seed_dir(seed)
    return [
        Detect(
            detector,
            out / "runs" / name / "last.pt",
            plan.world,
            split,
            out / "detections" / f"{name}_{split}.parquet",
            plan.workers,
            what=f"detecting with {name} on {split}",
            job_name=_job_name(plan, seed, f"detect-{name}-{split}"),
        )
        for name, (detector, _) in TRAININGS.items()
        for split in ((TUNE, REPORT) if name in TRAIN_DETECTIONS else (REPORT,))
    ]


def _job_name(plan: StudyPlan, seed: int, step: str) -> str:
    """A step's job folder name: ``seed1-train-fcos3d`` in a seed's folder, ``train-fcos3d`` in a
    single study's.
    """
    return f"seed{seed}-{step}" if plan.seed_folders else step


def fusion_rows(plan: StudyPlan, study: Study, seed: int) -> list[tuple[str, str, Path]]:
    """Tune on TUNE and fuse on REPORT with one seed's detections: the rows as (method, the setting
    chosen on TUNE or "", table). Method names stay the same over seeds, so the seeds' rows can be
    averaged; the chosen radius may differ per seed.
    """
    out = plan.seed_dir(seed)
    det, fused = out / "detections", out / "fused"
    gt_tune, gt_report = plan.output / f"gt_{TUNE}", plan.output / f"gt_{REPORT}"
    radii = {}
    for lidar in ("pointpillars_hier", "centerpoint_hier"):
        sweep = Sweep(
            det / f"{lidar}_{TUNE}.parquet",
            det / f"fcos3d_{TUNE}.parquet",
            gt_tune,
            out / "sweep" / lidar,
            SWEEP_RADII_M,
            plan.workers,
            what=f"sweeping the filter radius on {TUNE} ({lidar})",
        )
        study.run(sweep)
        best = sweep.best_radius_m()
        radii[lidar] = FALLBACK_RADIUS_M if best is None else best
        study.run(
            Fuse(
                "filter",
                det / f"{lidar}_{REPORT}.parquet",
                fused / f"{lidar}_filter.parquet",
                rgb=det / f"fcos3d_{REPORT}.parquet",
                radius_m=radii[lidar],
                what=f"filtering {lidar} on {REPORT}",
            )
        )
    cams = gt_report / "cameras.parquet"
    cp = det / f"centerpoint_hier_{REPORT}.parquet"
    b2d = det / f"centernet2_{REPORT}.parquet"
    study.run(
        Fuse(
            "rescore",
            cp,
            fused / "cp_rescore.parquet",
            boxes2d=b2d,
            cameras=cams,
            what=f"rescoring CenterPoint on {REPORT}",
        )
    )
    study.run(
        Fuse(
            "rescore",
            fused / "centerpoint_hier_filter.parquet",
            fused / "cp_filter_rescore.parquet",
            boxes2d=b2d,
            cameras=cams,
            what=f"filter + rescore on {REPORT}",
        )
    )
    for preset, slug, rule in (("lt3d-lf", "", "late fusion"), ("lt3d-lf-ijcv", "_ijcv", "the IJCV late-fusion rule")):
        calibration = out / f"latefusion{slug}_calib.json"
        study.run(
            Calibrate(
                det / f"centerpoint_hier_{TUNE}.parquet",
                det / f"centernet2_{TUNE}.parquet",
                gt_tune / "cameras.parquet",
                gt_tune,
                calibration,
                preset=preset,
                what=f"calibrating {rule} on {TUNE}",
            )
        )
        study.run(
            Fuse(
                "latefuse",
                cp,
                fused / f"cp_latefusion{slug}.parquet",
                boxes2d=b2d,
                cameras=cams,
                calibration=calibration,
                what=f"{'IJCV ' if slug else ''}late fusion on {REPORT}",
            )
        )
    study.run(
        EnsembleTables(
            (cp, det / f"pointpillars_hier_{REPORT}.parquet"),
            fused / "cp_pp_ensemble.parquet",
            what=f"ensembling CenterPoint and PointPillars on {REPORT}",
        )
    )
    return [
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


def seed_rows(
    plan: StudyPlan, study: Study, seed: int
) -> tuple[list[tuple[str, str, Path]], dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    """One seed's rows on REPORT (``fusion_rows``), each row's report, and each BASES row's paired
    scene-bootstrap difference to its base (``scene_gaps``). The trainings and detections run
    here unless a launcher ran them already.
    """
    for train in training_steps(plan, seed):
        study.run(train)
    for detect in detection_steps(plan, seed):
        study.run(detect)
    rows = fusion_rows(plan, study, seed)
    reports = {}
    gt_report = plan.output / f"gt_{REPORT}"
    for i, (method, _, table) in enumerate(rows):
        evaluation = Evaluate(
            gt_report,
            table,
            plan.seed_dir(seed) / "eval" / f"{i:02d}_{table.stem}",
            ranges_m=DIST_EDGES_M,
            what=f"evaluating {method}",
        )
        study.run(evaluation)
        reports[method] = evaluation.summary()
    return rows, reports, scene_gaps(plan, study, seed, {method: table for method, _, table in rows})


def scene_gaps(plan: StudyPlan, study: Study, seed: int, tables: dict[str, Path]) -> dict[str, dict[str, Any]]:
    """Method -> "<group>@<level>" -> {delta, lo, hi, p_better}: each BASES row minus its base on
    REPORT, paired over the same scene draws (one comparison a pair).
    """
    gaps = {}
    for i, (method, base) in enumerate(BASES.items()):
        comparison = Compare(
            plan.output / f"gt_{REPORT}",
            (tables[base], tables[method]),
            ("base", "row"),
            plan.seed_dir(seed) / "compare" / f"{i:02d}",
            SCENE_BOOTSTRAP,
            what=f"scene bootstrap of {method} against {base}",
        )
        study.run(comparison)
        gaps[method] = by_group_key(comparison.deltas("row"))
    return gaps


def by_group_key(block: dict[str, Any]) -> dict[str, Any]:
    """A compare.json block (a table's deltas, or the tables' mean) as "<group>@<level>" -> its
    entry, at LCA 0 and 1 (the keys of the study's tables).
    """
    levels = {key: key.split("@") for key in KEYS}
    return {key: (block if lvl == "0" else block["lca"][lvl])["groups"][g] for key, (g, lvl) in levels.items()}


def seed_mean_intervals(
    plan: StudyPlan, study: Study, tables: dict[str, list[Path]]
) -> dict[str, dict[str, dict[str, float]]]:
    """Method -> "<group>@<level>" -> {value, lo, hi}: the mean of the seeds' figures on REPORT with
    the scene-bootstrap interval of that mean (every seed's table scored on each draw:
    ``compare --mean``), one comparison a row.
    """
    intervals = {}
    for i, (method, paths) in enumerate(tables.items()):
        step = Compare(
            plan.output / f"gt_{REPORT}",
            tuple(paths),
            tuple(f"seed{s}" for s in plan.seeds),
            plan.output / "intervals" / f"{i:02d}",
            SCENE_BOOTSTRAP,
            what=f"scene bootstrap of the seed mean of {method}",
            mean=True,
        )
        study.run(step)
        intervals[method] = by_group_key(step.mean_figures())
    return intervals


def seed_ensemble(plan: StudyPlan, study: Study) -> str:
    """The training seeds' CenterPoint + hierarchy tables ensembled (WBF) on REPORT, scored with its
    scene-bootstrap interval and compared, paired over the same scene draws, with each seed's own
    table; ensemble.md says what the ensemble adds. Returns that Markdown.
    """
    from lt3d.study.tables import write_ensemble_table

    gt_report = plan.output / f"gt_{REPORT}"
    tables = {s: plan.seed_dir(s) / "detections" / f"centerpoint_hier_{REPORT}.parquet" for s in plan.seeds}
    fused = plan.output / "ensemble" / f"centerpoint_hier_seeds_{REPORT}.parquet"
    study.run(
        EnsembleTables(
            tuple(tables.values()),
            fused,
            what=f"ensembling the {len(plan.seeds)} seeds' CenterPoint + hierarchy on {REPORT}",
        )
    )
    evaluation = Evaluate(
        gt_report,
        fused,
        plan.output / "ensemble" / "eval",
        bootstrap=SCENE_BOOTSTRAP,
        plots=False,
        what="evaluating the seed ensemble",
    )
    study.run(evaluation)
    gains = {}
    for s, table in tables.items():
        comparison = Compare(
            gt_report,
            (table, fused),
            ("seed", "ensemble"),
            plan.output / "ensemble" / f"compare_seed{s}",
            SCENE_BOOTSTRAP,
            what=f"scene bootstrap of the seed ensemble against seed {s}",
        )
        study.run(comparison)
        gains[s] = comparison.deltas("ensemble")["groups"]
    return write_ensemble_table(plan.output, evaluation.summary(), gains)


def time_taken(seconds: float, done_before: int) -> str:
    """What the tables say of the time: the whole study's where this run did every step, else
    only this run's, saying that it resumed (the earlier runs' time is not known here).
    """
    if not done_before:
        return f"{seconds / 60:.0f} min in all"
    return f"{seconds / 60:.0f} min in this run, which resumed a study with {done_before} step(s) done"


def run_study(plan: StudyPlan, display: StudyDisplay | None = None, launcher: Any = None) -> StudyOutcome:
    """Run (or resume) the study of ``plan``; ``launcher`` (``lt3d.study.launchers``) runs every
    seed's trainings, then every detection, as jobs; None runs every step in this process.
    """
    from lt3d.study.plots import write_plots
    from lt3d.study.tables import (
        method_label,
        summary_row,
        val_counts,
        write_gap_table,
        write_seed_table,
        write_table,
    )

    display = display or StudyDisplay()
    plan.output.mkdir(parents=True, exist_ok=True)
    start = time.time()
    study = Study(plan.output, display)
    if plan.dataroot is None:
        study.run(
            MakeWorld(plan.world, plan.scenes, plan.samples_per_scene, plan.world_seed, plan.tail_boost, plan.workers)
        )
    for split in (TUNE, REPORT):
        study.run(ExportGT(plan.world, split, plan.output / f"gt_{split}"))
    counts = val_counts(plan.output / f"gt_{REPORT}")
    if launcher is not None:  # the long steps of every seed as jobs: all trainings, then all detections
        launcher.say = display.say
        trainings = [train for s in plan.seeds for train in training_steps(plan, s)]
        by_name = {train.job_name: train for train in trainings}
        train_jobs = [train.job() for train in trainings]
        trained = launcher.run(train_jobs, "the trainings", succeeded=lambda job: by_name[job.name].mark_trained())
        detect_jobs = [detect.job() for s in plan.seeds for detect in detection_steps(plan, s)]
        detected = launcher.run(detect_jobs, "the detections")
        study.record_jobs([*train_jobs, *detect_jobs], [*trained, *detected])
    per_seed: dict[int, dict[str, dict[str, float]]] = {}
    details: dict[str, list[str]] = {}
    tables: dict[str, list[Path]] = {}  # method -> its table of each seed
    gaps: dict[int, dict[str, dict[str, Any]]] = {}
    md = ""
    for seed in plan.seeds:
        rows, reports, gaps[seed] = seed_rows(plan, study, seed)
        display.say("writing the table and the plots")
        study.flush()
        per_seed[seed] = {method: summary_row(summary) for method, summary in reports.items()}
        for method, detail, table in rows:
            details.setdefault(method, []).append(detail)
            tables.setdefault(method, []).append(table)
        out = plan.seed_dir(seed)
        labelled = {method_label(m, [d]): per_seed[seed][m] for m, d, _ in rows}
        md = write_table(out, labelled, time_taken(time.time() - start, study.done_before), plan.preset, counts)
        write_plots(out, reports)
    if plan.seed_folders:
        labels = {method: method_label(method, ds) for method, ds in details.items()}
        intervals = seed_mean_intervals(plan, study, tables) if len(plan.seeds) > 1 else None
        took = time_taken(time.time() - start, study.done_before)
        md = write_seed_table(plan.output, per_seed, labels, took, plan.preset, plan.world_seed, counts, intervals)
        md += "\n" + write_gap_table(plan.output, per_seed, labels, gaps)
        if len(plan.seeds) > 1:  # one seed (--seeds 0) has nothing to ensemble
            md += "\n" + seed_ensemble(plan, study)
    return StudyOutcome(md, counts, (time.time() - start) / 60)

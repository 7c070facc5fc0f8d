"""The study's steps: each makes one output from files by library calls, and says the
``lt3d-fuse`` command line that makes the same output (``argv``), which the study records in
``commands.sh`` and a job launcher runs as a process.

A step is a frozen dataclass with ``what`` (a progress line), ``done`` (the file that exists once
it has run), ``argv()`` and ``run(display)``. ``run`` does what its command does, with the
command's defaults for every option the study does not set; tests/test_study_steps.py runs both
forms of each kind of step and compares their outputs.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from lt3d.study.launchers import Step as Job

# The study's world: the structure of the one the bundled weights were trained on (3 LiDAR sweeps
# a keyframe, quarter-size images).
WORLD_SWEEPS = 3
WORLD_IMAGE_SCALE = 0.25
PROTOCOL = "nuscenes-lt3d"
# Training settings said by their own train options in the command lines (the rest as --set).
_TRAIN_SHORTHANDS = {
    "train.epochs": "--epochs",
    "train.samples_per_epoch": "--samples-per-epoch",
    "train.batch_size": "--batch-size",
    "train.lr": "--lr",
    "head": "--head",
}


class TrainDisplay(Protocol):
    """What shows one training's progress (``lt3d.cli.progress.TrainProgress``): told of every
    optimiser step, and of the engine's other lines.
    """

    def __call__(self, step: Any) -> None: ...

    def say(self, line: str) -> None: ...


def _quiet_training() -> AbstractContextManager[TrainDisplay | None]:
    return nullcontext(None)


def _quiet_count(title: str, total: int) -> AbstractContextManager[Callable[[int], None]]:
    return nullcontext(lambda _done: None)


@dataclass(frozen=True)
class StudyDisplay:
    """How a study shows its progress; shows nothing by default.

    Attributes:
        say: called as each step starts, with its ``what``.
        training: opens the display of one training (a context manager yielding a ``TrainDisplay``).
        counting: ``counting(title, total)`` opens a count (scenes generated, samples detected),
            a context manager yielding ``update(done)``.
    """

    say: Callable[[str], None] = lambda _what: None
    training: Callable[[], AbstractContextManager[TrainDisplay | None]] = _quiet_training
    counting: Callable[[str, int], AbstractContextManager[Callable[[int], None]]] = _quiet_count


class StudyStep(Protocol):
    """One step of the study: ``what`` it does (a progress line), the file that exists once it has
    run (``done``), the ``lt3d-fuse`` arguments that do the same, and ``run``, which does it here.
    """

    @property
    def what(self) -> str: ...

    @property
    def done(self) -> Path: ...

    def argv(self) -> tuple[str, ...]: ...

    def run(self, display: StudyDisplay) -> None: ...


def _args(*parts: Any) -> tuple[str, ...]:
    return tuple(str(p) for p in parts)


@dataclass(frozen=True)
class MakeWorld:
    """The synthetic long-tailed world (``lt3d-fuse synth``) at the study's structure."""

    root: Path
    scenes: int
    samples_per_scene: int
    seed: int
    tail_boost: float
    workers: int
    what: str = "generating the world"

    @property
    def done(self) -> Path:
        return self.root / "splits.json"

    def config(self) -> Any:
        from lt3d.data.synth import SynthConfig

        return SynthConfig(
            scenes=self.scenes,
            samples_per_scene=self.samples_per_scene,
            seed=self.seed,
            sweeps=WORLD_SWEEPS,
            image_scale=WORLD_IMAGE_SCALE,
            tail_boost=self.tail_boost,
            workers=self.workers,
        )

    def argv(self) -> tuple[str, ...]:
        return _args(
            "synth",
            "-o",
            self.root,
            "--scenes",
            self.scenes,
            "--samples-per-scene",
            self.samples_per_scene,
            "--seed",
            self.seed,
            "--sweeps",
            WORLD_SWEEPS,
            "--image-scale",
            WORLD_IMAGE_SCALE,
            "--tail-boost",
            self.tail_boost,
            "--workers",
            self.workers,
        )

    def run(self, display: StudyDisplay) -> None:
        from lt3d.data.synth import generate
        from lt3d.errors import LT3DError
        from lt3d.files import atomic_output_dir

        if self.root.exists() and any(self.root.iterdir()):
            raise LT3DError(f"{self.root}: exists and is not empty; choose a new folder")
        with display.counting("synth: scenes", self.scenes) as update, atomic_output_dir(self.root) as tmp:
            generate(tmp, self.config(), progress=lambda done, total: update(done))


@dataclass(frozen=True)
class ExportGT:
    """One split's GT_DIR (``lt3d-fuse gt``): boxes, frames, cameras, bike racks and the 2D GT."""

    dataroot: Path
    split: str
    out: Path

    @property
    def what(self) -> str:
        return f"GT of {self.split}"

    @property
    def done(self) -> Path:
        return self.out / "gt.parquet"

    def argv(self) -> tuple[str, ...]:
        return _args("gt", "--dataroot", self.dataroot, "--split", self.split, "-o", self.out)

    def run(self, display: StudyDisplay) -> None:
        from lt3d.data.datasets import DatasetSplit, export_gt

        export_gt(self.out, DatasetSplit(dataroot=self.dataroot, split=self.split), taxonomy=PROTOCOL)


@dataclass(frozen=True)
class Train:
    """One training on the world's train split (``lt3d-fuse train``), resumed from the run's
    ``last.pt`` where one is there; ``done`` is the run's ``done.json``, which the study writes when
    the training has finished (``mark_trained``).

    ``settings`` are config fields set on the preset (dotted path -> value, e.g.
    ``("train.epochs", 3)``), in the command line as train's own options where it has them.
    """

    detector: str
    dataroot: Path
    run_dir: Path
    preset: str
    seed: int
    workers: int
    settings: tuple[tuple[str, Any], ...] = ()
    what: str = ""
    job_name: str = ""
    resume: bool | None = None  # None: resume when the run has a last.pt

    @property
    def done(self) -> Path:
        return self.run_dir / "done.json"

    def resumes(self) -> bool:
        return self.checkpoint.is_file() if self.resume is None else self.resume

    @property
    def checkpoint(self) -> Path:
        return self.run_dir / "last.pt"

    def argv(self) -> tuple[str, ...]:
        options: list[Any] = []
        for key, value in self.settings:
            if key == "hierarchy":
                options.append("--hierarchy" if value else "--no-hierarchy")
            elif key in _TRAIN_SHORTHANDS:
                options += [_TRAIN_SHORTHANDS[key], value]
            else:
                options += ["--set", f"{key}={json.dumps(value)}"]
        resume = ["--resume"] if self.resumes() else []
        return _args(
            "train",
            self.detector,
            "--dataroot",
            self.dataroot,
            "--split",
            "train",
            "-o",
            self.run_dir,
            "--preset",
            self.preset,
            "--seed",
            self.seed,
            "--workers",
            self.workers,
            *options,
            *resume,
        )

    def job(self) -> Job:
        return Job(self.argv(), self.done, self.what, self.job_name, resume_from=self.checkpoint)

    def run(self, display: StudyDisplay) -> None:
        from lt3d.data.datasets import DatasetSplit
        from lt3d.detectors import registry
        from lt3d.detectors.config_overrides import resolve_config
        from lt3d.detectors.contract import TrainRequest
        from lt3d.detectors.engine.train import train

        plugin = registry.get(self.detector)
        cfg = resolve_config(plugin, self.preset, overrides=dict(self.settings))
        source = plugin.open_source(cfg, DatasetSplit(dataroot=self.dataroot, split="train"), taxonomy=PROTOCOL)
        with display.training() as shown:
            request = TrainRequest(
                self.detector,
                self.preset,
                self.run_dir,
                workers=self.workers,
                seed=self.seed,
                resume=self.resumes(),
                progress=shown,
                say=shown.say if shown is not None else None,
            )
            train(plugin, cfg, source, request)
        self.mark_trained()

    def mark_trained(self) -> None:
        """The run's done.json: the training finished (a later study skips it)."""
        from lt3d.files import write_text

        write_text(self.done, json.dumps({"detector": self.detector, "preset": self.preset, "seed": self.seed}))


@dataclass(frozen=True)
class Detect:
    """A trained detector's table on one split (``lt3d-fuse detect``, its default settings)."""

    detector: str
    checkpoint: Path
    dataroot: Path
    split: str
    output: Path
    workers: int
    what: str = ""
    job_name: str = ""
    batch_size: int = 4  # detect's default

    @property
    def done(self) -> Path:
        return self.output

    def argv(self) -> tuple[str, ...]:
        return _args(
            "detect",
            self.detector,
            "--checkpoint",
            self.checkpoint,
            "--dataroot",
            self.dataroot,
            "--split",
            self.split,
            "-o",
            self.output,
            "--workers",
            self.workers,
        )

    def job(self) -> Job:
        return Job(self.argv(), self.done, self.what, self.job_name)

    def run(self, display: StudyDisplay) -> None:
        from functools import partial

        from lt3d.data.datasets import DatasetSplit
        from lt3d.detectors import registry
        from lt3d.detectors.engine.checkpoint import load_checkpoint
        from lt3d.detectors.files import check_detect_output, detect_to_file

        plugin = registry.get(self.detector)
        check_detect_output(plugin, self.output)
        detect_to_file(
            plugin,
            load_checkpoint(self.detector, self.checkpoint),
            self.output,
            DatasetSplit(dataroot=self.dataroot, split=self.split),
            batch_size=self.batch_size,
            workers=self.workers,
            counting=partial(display.counting, f"detect {self.detector}"),
        )


@dataclass(frozen=True)
class Sweep:
    """The filter radius swept on a tuning split (``lt3d-fuse sweep`` with the nuscenes-lt3d
    preset's classes); its ``sweep.json`` names the best radius.
    """

    lidar: Path
    rgb: Path
    gt: Path
    out: Path
    radii_m: tuple[float, ...]
    workers: int
    what: str = ""

    @property
    def done(self) -> Path:
        return self.out / "sweep.json"

    def argv(self) -> tuple[str, ...]:
        return _args(
            "sweep",
            "--lidar",
            self.lidar,
            "--rgb",
            self.rgb,
            "--gt",
            self.gt,
            "--preset",
            PROTOCOL,
            "--radii",
            ",".join(f"{r:g}" for r in self.radii_m),
            "-o",
            self.out,
            "--workers",
            self.workers,
            "-q",
        )

    def best_radius_m(self) -> float | None:
        """The radius the sweep chose (None: no filter was best), once it has run."""
        best = json.loads(self.done.read_text())["best_radius_overall"]
        return None if best is None else float(best)

    def run(self, display: StudyDisplay) -> None:
        from lt3d.fusion.files import sweep_files
        from lt3d.fusion.filter import Filter

        base = Filter.from_preset(PROTOCOL, classes=None, class_agnostic=False, min_rgb_score=0.0)
        sweep_files(
            self.lidar, self.rgb, self.gt, self.out, self.radii_m, base=base, protocol=PROTOCOL, workers=self.workers
        )


@dataclass(frozen=True)
class Fuse:
    """One fusion stage over a LiDAR table (``lt3d-fuse filter``, ``rescore`` or ``latefuse``):
    the nuscenes-lt3d filter at ``radius_m``, rescoring with its default factors, or late fusion
    with the rule and factors of a ``calibration`` file.
    """

    command: str
    lidar: Path
    output: Path
    rgb: Path | None = None
    boxes2d: Path | None = None
    cameras: Path | None = None
    radius_m: float | None = None
    calibration: Path | None = None
    what: str = ""

    @property
    def done(self) -> Path:
        return self.output

    def stage(self) -> Any:
        from lt3d.errors import LT3DError
        from lt3d.fusion import Calibration, Filter, LateFusion, Rescore

        if self.command == "filter":
            return Filter.from_preset(
                PROTOCOL,
                radius_m=self.radius_m,
                classes=None,
                radius_per_class_m=None,
                class_agnostic=False,
                min_rgb_score=0.0,
            )
        if self.command == "rescore":
            return Rescore()
        if self.command == "latefuse" and self.calibration is not None:
            return LateFusion.from_calibration(Calibration.read(self.calibration))
        raise LT3DError(f"a study's fusion step is filter, rescore or latefuse with a calibration, not {self.command}")

    def argv(self) -> tuple[str, ...]:
        options: list[Any] = ["--lidar", self.lidar]
        for flag, path in (("--rgb", self.rgb), ("--boxes2d", self.boxes2d), ("--cameras", self.cameras)):
            if path is not None:
                options += [flag, path]
        if self.command == "filter":
            options += ["--preset", PROTOCOL, "--radius", self.radius_m]
        if self.calibration is not None:
            options += ["--calibration", self.calibration]
        return _args(self.command, *options, "-o", self.output, "-q")

    def run(self, display: StudyDisplay) -> None:
        from lt3d.fusion.files import fuse_files

        fuse_files(
            self.stage(),
            self.lidar,
            self.output,
            rgb=self.rgb,
            boxes2d=self.boxes2d,
            cameras=self.cameras,
            tool=f"lt3d-fuse {self.command}",
        )


@dataclass(frozen=True)
class Calibrate:
    """Late fusion's calibration fitted on a tuning split (``lt3d-fuse calibrate``)."""

    lidar: Path
    boxes2d: Path
    cameras: Path
    gt: Path
    output: Path
    preset: str = "lt3d-lf"
    what: str = ""

    @property
    def done(self) -> Path:
        return self.output

    def argv(self) -> tuple[str, ...]:
        preset = ("--preset", self.preset) if self.preset != "lt3d-lf" else ()
        return _args(
            "calibrate",
            "--lidar",
            self.lidar,
            "--boxes2d",
            self.boxes2d,
            "--cameras",
            self.cameras,
            "--gt",
            self.gt,
            *preset,
            "-o",
            self.output,
            "-q",
        )

    def run(self, display: StudyDisplay) -> None:
        from lt3d.fusion.files import calibrate_files

        calibrate_files(self.lidar, self.boxes2d, self.cameras, self.gt, self.output, preset=self.preset)


@dataclass(frozen=True)
class EnsembleTables:
    """Detection tables of the same samples fused into one (``lt3d-fuse ensemble``): weighted
    boxes fusion at rotated BEV IoU ``iou`` (ensemble's defaults otherwise).
    """

    tables: tuple[Path, ...]
    output: Path
    method: str = "wbf"
    iou: float = 0.55
    what: str = ""

    @property
    def done(self) -> Path:
        return self.output

    def argv(self) -> tuple[str, ...]:
        return _args("ensemble", *self.tables, "--method", self.method, "--iou", self.iou, "-o", self.output, "-q")

    def run(self, display: StudyDisplay) -> None:
        from lt3d.fusion.ensemble import Ensemble
        from lt3d.fusion.files import ensemble_files

        stage = Ensemble(method=self.method, iou_threshold=self.iou, max_per_sample=500)
        ensemble_files(stage, self.tables, self.output)


@dataclass(frozen=True)
class Evaluate:
    """A table scored on a GT_DIR under the nuscenes-lt3d protocol (``lt3d-fuse eval``): the
    report folder, with its summary figures unless ``plots`` is off, per distance bin with
    ``ranges_m`` and with a ``bootstrap``-draw scene bootstrap (seed 0) when it is > 0.
    """

    gt: Path
    pred: Path
    out: Path
    ranges_m: tuple[float, ...] | None = None
    bootstrap: int = 0
    plots: bool = True
    what: str = ""

    @property
    def done(self) -> Path:
        return self.out / "metrics_summary.json"

    def argv(self) -> tuple[str, ...]:
        options: list[Any] = []
        if self.ranges_m is not None:
            options += ["--ranges", ",".join(f"{r:g}" for r in self.ranges_m)]
        if self.bootstrap:
            options += ["--bootstrap", self.bootstrap, "--seed", 0]
        if not self.plots:
            options.append("--no-plots")
        return _args(
            "eval", "--gt", self.gt, "--pred", self.pred, "--protocol", PROTOCOL, *options, "-o", self.out, "-q"
        )

    def run(self, display: StudyDisplay) -> None:
        from lt3d.eval_files import evaluate_files

        evaluate_files(
            self.gt,
            self.pred,
            self.out,
            protocol=PROTOCOL,
            ranges_m=self.ranges_m,
            bootstrap=self.bootstrap,
            seed=0,
            plots="summary" if self.plots else "none",
        )

    def summary(self) -> dict[str, Any]:
        """The report's metrics_summary.json, once the step has run."""
        result: dict[str, Any] = json.loads(self.done.read_text())
        return result


@dataclass(frozen=True)
class Compare:
    """Tables compared with the first of them on a GT_DIR, paired over the same ``bootstrap``
    scene draws (seed 0; ``lt3d-fuse compare`` without its figure); with ``mean`` also their mean
    with its interval (``compare --mean``: the tables are one method's training seeds).
    """

    gt: Path
    preds: tuple[Path, ...]
    names: tuple[str, ...]
    out: Path
    bootstrap: int
    what: str = ""
    mean: bool = False

    @property
    def done(self) -> Path:
        return self.out / "compare.json"

    def argv(self) -> tuple[str, ...]:
        preds = [part for pred in self.preds for part in ("--pred", pred)]
        return _args(
            "compare",
            "--gt",
            self.gt,
            *preds,
            "--names",
            ",".join(self.names),
            "--protocol",
            PROTOCOL,
            "--bootstrap",
            self.bootstrap,
            "--seed",
            0,
            *(("--mean",) if self.mean else ()),
            "--no-plots",
            "-q",
            "-o",
            self.out,
        )

    def run(self, display: StudyDisplay) -> None:
        from lt3d.eval_files import compare_files

        compare_files(
            self.gt,
            self.preds,
            self.out,
            names=self.names,
            protocol=PROTOCOL,
            bootstrap=self.bootstrap,
            seed=0,
            mean=self.mean,
            plots=False,
        )

    def deltas(self, name: str) -> dict[str, Any]:
        """compare.json's differences of the table named ``name`` minus the first, once it has run."""
        result: dict[str, Any] = json.loads(self.done.read_text())["deltas"][name]
        return result

    def mean_figures(self) -> dict[str, Any]:
        """compare.json's mean of the tables with its intervals (a ``mean`` step, once it has run)."""
        result: dict[str, Any] = json.loads(self.done.read_text())["mean"]
        return result


@dataclass(frozen=True)
class Evaluate2D:
    """A 2D detector's table scored on a GT_DIR's projected GT (``lt3d-fuse eval2d``, no figures)."""

    gt: Path
    pred: Path
    out: Path
    what: str = ""

    @property
    def done(self) -> Path:
        return self.out / "metrics_summary.json"

    def argv(self) -> tuple[str, ...]:
        return _args("eval2d", "--gt", self.gt, "--pred", self.pred, "-o", self.out, "--no-plots", "-q")

    def run(self, display: StudyDisplay) -> None:
        from lt3d.eval_files import evaluate_2d_files

        evaluate_2d_files(self.gt, self.pred, self.out, taxonomy=PROTOCOL, plots=False)

"""Launchers for the study's long steps: each a plain ``lt3d-fuse`` command line.

``reproduce`` runs most steps in its own process, one after another. With a submitit launcher the
long, independent ones — every seed's trainings, then every detection — go out as jobs: on a SLURM
cluster one job array per batch (``SlurmLauncher``), or as local processes through submitit's
local executor, at most ``jobs`` at once (``LocalJobsLauncher``, what the tests use). Each job
runs ``python -m lt3d <argv>`` and writes, in ``<study>/jobs/<step>/``, ``command.sh`` (its
command line, to re-run by hand) and ``log.txt`` (what it printed); submitit's own files are in
``<study>/jobs/submitit/``. A step whose output exists is not submitted, so a re-run of the study
submits only what is missing; a job SLURM requeues after preemption starts its command again,
and ``train --resume`` (the study passes it when a ``last.pt`` exists) picks up from the
checkpoint. The launcher waits for the batch and, if any job failed, says which, with its log.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError

LAUNCHERS = ("local", "submitit", "submitit-local")


def command_line(argv: Sequence[str]) -> str:
    """``lt3d-fuse`` arguments as the shell line that runs them (each argument quoted)."""
    return "lt3d-fuse " + " ".join(shlex.quote(a) for a in argv)


@dataclass(frozen=True)
class Step:
    """One study step: ``lt3d-fuse`` arguments, the file that exists once it has run, a progress
    line, a folder name for its job, and for a training the checkpoint whose presence when the job
    starts adds ``--resume`` (so a job SLURM requeues after preemption continues from it).
    """

    argv: tuple[str, ...]
    done: Path
    what: str
    name: str
    resume_from: Path | None = None

    @property
    def command_line(self) -> str:
        return command_line(self.argv)


@dataclass(frozen=True)
class SlurmOptions:
    """SLURM settings of the jobs (``sbatch`` options through submitit).

    Attributes:
        partition: the partition (None: the cluster's default).
        gpus_per_job: GPUs each job asks for.
        time_min: each job's time limit, minutes.
        array_parallelism: how many jobs of an array run at once.
        extra: further ``sbatch`` options, name -> value (e.g. {"account": "lt3d", "qos": "high"}).
    """

    partition: str | None = None
    gpus_per_job: int = 1
    time_min: int = 24 * 60
    array_parallelism: int = 18
    extra: dict[str, str] = field(default_factory=dict)


def run_step(argv: list[str], log: str, resume_from: str | None = None) -> None:
    """A job's body: ``python -m lt3d argv`` (with ``--resume`` when ``resume_from`` exists by
    then), its output in ``log``; a non-zero exit raises.
    """
    if resume_from is not None and Path(resume_from).exists() and "--resume" not in argv:
        argv = [*argv, "--resume"]
    with open(log, "ab") as out:
        code = subprocess.run([sys.executable, "-m", "lt3d", *argv], stdout=out, stderr=subprocess.STDOUT).returncode
    if code:
        raise RuntimeError(f"exit status {code}; log {log}")


class JobsLauncher:
    """Submits the steps not done yet as submitit jobs and waits for them (subclasses make the executor)."""

    def __init__(self, study_dir: Path, say: Callable[[str], None] = lambda _: None) -> None:
        self.folder = Path(study_dir) / "jobs"
        self.say = say

    def executor(self) -> Any:  # pragma: no cover - each subclass makes its own
        raise NotImplementedError

    def log(self, step: Step) -> Path:
        """The job's output, in its folder."""
        return self.folder / step.name / "log.txt"

    def prepare(self, steps: list[Step]) -> list[Step]:
        """The steps to submit (their outputs missing), their job folders written (``command.sh``)."""
        todo = [step for step in steps if not step.done.exists()]
        for step in todo:
            self.log(step).parent.mkdir(parents=True, exist_ok=True)
            (self.folder / step.name / "command.sh").write_text(f"#!/bin/sh\n{step.command_line}\n")
        return todo

    def job_args(self, step: Step) -> tuple[list[str], str, str | None]:
        """``run_step``'s arguments for ``step``."""
        return list(step.argv), str(self.log(step)), str(step.resume_from) if step.resume_from is not None else None

    def submit(self, todo: list[Step]) -> list[Any]:
        executor = self.executor()
        jobs: list[Any] = executor.map_array(run_step, *zip(*(self.job_args(step) for step in todo)))
        return jobs

    def run(self, steps: list[Step], what: str, succeeded: Callable[[Step], None] | None = None) -> list[Step]:
        """Run ``steps`` (a batch with no order among them) as jobs; ``succeeded(step)`` for each
        job that finished well (before any failure is raised, so that a re-run skips them); raise
        if any failed. Returns the steps submitted (the others were done already).
        """
        todo = self.prepare(steps)
        if not todo:
            return []
        self.say(f"{what}: {len(todo)} job(s) submitted ({type(self).__name__})")
        self.wait(todo, self.submit(todo), succeeded)
        return todo

    def wait(self, todo: list[Step], jobs: list[Any], succeeded: Callable[[Step], None] | None = None) -> None:
        failed = []
        for step, job in zip(todo, jobs):
            try:
                job.result()
            except Exception as exc:  # a failed job: submitit's error holds the job's traceback
                failed.append(f"{step.name} ({step.command_line}): {_why(str(exc))}; log {self.log(step)}")
                continue
            if succeeded is not None:
                succeeded(step)
        if failed:
            raise LT3DError(f"reproduce: {len(failed)} job(s) failed: " + " | ".join(failed))


class LocalJobsLauncher(JobsLauncher):
    """submitit's local executor: the jobs as local processes, at most ``jobs`` at once."""

    def __init__(self, study_dir: Path, jobs: int = 2, say: Callable[[str], None] = lambda _: None) -> None:
        super().__init__(study_dir, say)
        if jobs < 1:
            raise LT3DError(f"launcher: jobs must be >= 1, got {jobs}")
        self.jobs = jobs

    def executor(self) -> Any:
        import submitit

        executor = submitit.LocalExecutor(folder=self.folder / "submitit")
        executor.update_parameters(timeout_min=7 * 24 * 60)
        return executor

    def submit(self, todo: list[Step]) -> list[Any]:
        # The local executor starts every job it is given at once: hand them over ``jobs`` at a time.
        executor = self.executor()
        jobs: list[Any] = []
        pending = list(todo)
        while pending or any(not j.done() for j in jobs):
            while pending and sum(not j.done() for j in jobs) < self.jobs:
                jobs.append(executor.submit(run_step, *self.job_args(pending.pop(0))))
            time.sleep(0.5)
        return jobs


class SlurmLauncher(JobsLauncher):
    """A SLURM cluster: each batch one job array (``sbatch`` through submitit)."""

    def __init__(self, study_dir: Path, options: SlurmOptions, say: Callable[[str], None] = lambda _: None) -> None:
        super().__init__(study_dir, say)
        self.options = options

    def executor(self) -> Any:
        import submitit

        o = self.options
        executor = submitit.SlurmExecutor(folder=self.folder / "submitit")
        params = {
            "time": o.time_min,
            "gpus_per_node": o.gpus_per_job,
            "array_parallelism": o.array_parallelism,
            "job_name": "lt3d-study",
            "additional_parameters": dict(o.extra),
        }
        if o.partition:
            params["partition"] = o.partition
        executor.update_parameters(**params)
        return executor


def _why(message: str) -> str:
    """The reason in a failed job's error: run_step's "exit status N", else its last line."""
    for line in reversed(message.splitlines()):
        if "exit status " in line:
            return "exit status " + line.split("exit status ", 1)[1].split(";")[0].strip()
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    return lines[-1] if lines else "failed"


def check_submitit() -> None:
    """Refuse a submitit launcher up front when submitit is not installed."""
    try:
        import submitit  # noqa: F401
    except ImportError:
        raise LT3DError("the submitit launchers need submitit (pip install 'lt3d-fuse[cluster]')") from None

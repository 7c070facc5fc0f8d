"""Progress display for long commands on stderr: a rich bar on a terminal, plain timed lines in a log."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lt3d.detectors.contract import TrainStep


@contextlib.contextmanager
def stage_progress(title: str, enabled: bool = True, total: int | None = None) -> Iterator[Callable[[str], None]]:
    """Yields ``say(message)``: each call completes the previous stage and names the next one.

    With ``total`` (the number of stages) a bar fills as the stages pass; without it a spinner
    shows the current stage. Elapsed time is shown throughout, the total at the end. When stderr is
    not a terminal (a log file, CI) each stage is one plain line instead,
    ``title: [k/total] message (+elapsed s)``, flushed as it happens, so a redirected log shows the
    stages as they pass.
    """
    if not enabled:
        yield lambda _msg: None
        return
    import sys

    if not sys.stderr.isatty():
        start = time.time()
        calls = 0

        def say_line(message: str) -> None:
            nonlocal calls
            calls += 1
            count = f"[{calls}/{total}] " if total is not None else ""
            print(f"{title}: {count}{message} (+{time.time() - start:.1f} s)", file=sys.stderr, flush=True)

        yield say_line
        print(f"{title}: done in {time.time() - start:.1f} s", file=sys.stderr, flush=True)
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    columns = [SpinnerColumn(), TextColumn("{task.description}")]
    if total is not None:
        columns += [BarColumn(), MofNCompleteColumn()]
    columns.append(TimeElapsedColumn())
    start = time.time()
    with Progress(*columns, console=console, transient=True) as progress:
        task = progress.add_task(f"{title}: starting", total=total)
        calls = 0

        def say(message: str) -> None:
            nonlocal calls
            if calls:
                progress.advance(task)
            calls += 1
            progress.update(task, description=f"{title}: {message}")

        yield say
    console.print(f"{title}: done in {time.time() - start:.1f} s", style="dim")


@contextlib.contextmanager
def count_progress(title: str, total: int, enabled: bool = True, unit: str = "") -> Iterator[Callable[[int], None]]:
    """Yields ``update(done)`` for a countable job (scenes, samples): a rich bar on a terminal;
    otherwise a plain line at every tenth of ``total`` with the elapsed time, flushed.
    """
    import sys

    if not enabled:
        yield lambda _done: None
        return
    start = time.time()
    if not sys.stderr.isatty():
        reported = [0]

        def update_line(done: int) -> None:
            if done == total or done * 10 // max(total, 1) > reported[0] * 10 // max(total, 1):
                reported[0] = done
                print(
                    f"{title}: {done}/{total}{' ' + unit if unit else ''} (+{time.time() - start:.1f} s)",
                    file=sys.stderr,
                    flush=True,
                )

        yield update_line
        return
    from rich.console import Console
    from rich.progress import Progress

    with Progress(transient=True, console=Console(stderr=True)) as bar:
        task = bar.add_task(title, total=total)
        yield lambda done: bar.update(task, completed=done)


class TrainProgress:
    """A training's progress on stderr, fed ``TrainStep``s by the engine: a rich bar (epoch, step m
    of n, running losses, samples/s, elapsed and ETA) on a terminal; when stderr is not one, a
    plain line every ``LOG_EVERY_STEPS`` steps and at each epoch's end. ``say`` prints the
    engine's other lines as ``train: ...``. Use it as a context manager (the bar stops at the end).
    """

    LOG_EVERY_STEPS = 20

    def __init__(self) -> None:
        import sys

        self.lines = not sys.stderr.isatty()
        self.start = time.time()
        self.mean: float | None = None
        self.bar: Any = None  # a rich Progress, made at the first step
        self.task: Any = None

    def __enter__(self) -> TrainProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()

    def say(self, line: str) -> None:
        import sys

        print(f"train: {line}", file=sys.stderr, flush=True)

    def __call__(self, step: TrainStep) -> None:
        import math
        import sys

        loss = step.loss
        self.mean = loss if self.mean is None or not math.isfinite(self.mean) else 0.95 * self.mean + 0.05 * loss
        text = (
            f"loss {self.mean:.3f} "
            + " ".join(f"{k} {v:.3f}" for k, v in step.parts.items())
            + f" | {step.samples_per_s:.1f} samples/s"
        )
        if self.lines:
            if step.step % self.LOG_EVERY_STEPS == 0 or step.epoch_end or step.step == step.total_steps:
                print(
                    f"train: epoch {step.epoch}/{step.epochs} step {step.step}/{step.total_steps} {text} "
                    f"(+{time.time() - self.start:.0f} s)",
                    file=sys.stderr,
                    flush=True,
                )
            return
        if self.bar is None:
            self.bar = self._bar(step)
        self.bar.update(self.task, advance=1, description=f"train epoch {step.epoch}/{step.epochs}", losses=text)

    def _bar(self, first: TrainStep) -> Any:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[losses]}"),
            console=Console(stderr=True),
            transient=True,
        )
        self.task = bar.add_task("train", total=first.total_steps, completed=first.step - 1, losses="")
        bar.start()
        return bar

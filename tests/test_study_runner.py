"""The study runner's account of a run: which steps an earlier run had done (so that its table
says the time was one run's of a resumed study), and which this run made itself, by a step or a
job.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lt3d.study.launchers import Step as Job
from lt3d.study.runner import Study, time_taken


@dataclass(frozen=True)
class _Touch:
    """A step whose work is to write its one output."""

    done: Path
    what: str = "touching"

    def argv(self) -> tuple[str, ...]:
        return ("touch", str(self.done))

    def run(self, display) -> None:
        self.done.write_text("made")


def test_only_what_an_earlier_run_made_counts_as_done_before(tmp_path):
    earlier, fresh, by_job, skipped_job = (tmp_path / name for name in ("a", "b", "c", "d"))
    earlier.write_text("an earlier run's")
    skipped_job.write_text("an earlier run's")
    study = Study(tmp_path)
    study.run(_Touch(earlier))
    assert study.done_before == 1
    study.run(_Touch(fresh))
    study.run(_Touch(fresh))  # listed again by a later step: this run's own output
    assert fresh.read_text() == "made" and study.done_before == 1
    jobs = [Job(("touch", str(p)), p, "touching", p.name) for p in (by_job, skipped_job)]
    by_job.write_text("made by the job")  # what a launcher's job does before the run records it
    study.record_jobs(jobs, [jobs[0]])  # the second one was done before the launcher ran
    assert study.done_before == 2
    study.run(_Touch(by_job))  # the step after the job finds the job's output
    study.run(_Touch(skipped_job))  # ... and the step of the job done before, counted once
    assert study.done_before == 2 and by_job.read_text() == "made by the job"
    commands = (tmp_path / "commands.sh").read_text()
    # commands.sh marks every skipped step so (a, b listed again, d; the steps after the jobs are
    # not flushed yet); done_before counts only the earlier run's
    assert commands.count("# done already: ") == 3 and "# as a job (jobs/c/): lt3d-fuse touch " in commands


def test_the_time_is_the_studys_only_when_this_run_did_every_step():
    assert time_taken(150, 0) == "2 min in all"
    assert time_taken(150, 41) == "2 min in this run, which resumed a study with 41 step(s) done"

"""The study's launchers: jobs through submitit's local executor (failures reported with their
logs, a re-run submitting only what is missing), the SLURM submission rendered through submitit
with a stand-in ``sbatch`` (no cluster is reachable here), a requeued training resuming, and a toy
study whose tables are the same with the jobs launcher as with the local one.
"""

import json
import os
from pathlib import Path

import pytest

from lt3d.errors import LT3DError

submitit = pytest.importorskip("submitit", reason="the cluster launchers need submitit: pip install -e .[dev]")

from lt3d.cli.reproduce_cmd import parse_slurm_extra  # noqa: E402
from lt3d.study.launchers import LocalJobsLauncher, SlurmLauncher, SlurmOptions, Step, run_step  # noqa: E402


def convert_step(tmp_path: Path, name: str, source: Path) -> Step:
    out = tmp_path / f"{name}.json"
    return Step(("convert", str(source), "-o", str(out)), out, f"converting {name}", name)


def a_table(path: Path) -> Path:
    from test_fusion import boxes3d

    from lt3d.tables import write_parquet

    write_parquet(boxes3d([("s0", "car", 1, 2, 0, 0.5)]), path)
    return path


def test_local_jobs_report_failures_and_a_rerun_submits_only_what_is_missing(tmp_path):
    good = convert_step(tmp_path, "good", a_table(tmp_path / "in.parquet"))
    bad = convert_step(tmp_path, "bad", tmp_path / "missing.parquet")
    launcher = LocalJobsLauncher(tmp_path / "study", jobs=2)
    with pytest.raises(
        LT3DError,
        match=r"1 job\(s\) failed: bad \(lt3d-fuse convert .*missing.parquet.*\): "
        r"exit status 1; log .*jobs/bad/log.txt",
    ):
        launcher.run([good, bad], "the batch")
    assert good.done.exists() and not bad.done.exists()
    jobs = tmp_path / "study" / "jobs"
    assert (jobs / "good" / "command.sh").read_text().splitlines()[1] == good.command_line
    assert "missing.parquet" in (jobs / "bad" / "log.txt").read_text()  # the step's own error, in its log
    # The missing input appears; a second run submits only the failed step, which now completes.
    a_table(tmp_path / "missing.parquet")
    (jobs / "good" / "log.txt").unlink()
    assert [s.name for s in launcher.prepare([good, bad])] == ["bad"]
    launcher.run([good, bad], "the batch")
    assert bad.done.exists() and not (jobs / "good" / "log.txt").exists()
    assert json.loads(bad.done.read_text())  # a results JSON


def test_slurm_submission_renders_the_options(tmp_path, monkeypatch):
    """Submitit's SLURM executor, its sbatch a stand-in that records the submission."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "sbatch").write_text('#!/bin/sh\necho "Submitted batch job 4242"\n')
    (bin_dir / "srun").write_text("#!/bin/sh\nexit 0\n")
    for tool in ("sbatch", "srun"):
        os.chmod(bin_dir / tool, 0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    options = SlurmOptions(
        partition="gpu",
        gpus_per_job=2,
        time_min=90,
        array_parallelism=2,
        extra=parse_slurm_extra(["account=lt3d", "qos=high"]),
    )
    launcher = SlurmLauncher(tmp_path / "study", options)
    steps = [
        Step(
            ("train", "centerpoint", "-o", str(tmp_path / f"run{i}")),
            tmp_path / f"run{i}" / "done.json",
            "training",
            f"seed{i}-train-centerpoint",
            resume_from=tmp_path / f"run{i}" / "last.pt",
        )
        for i in range(3)
    ]
    jobs = launcher.submit(launcher.prepare(steps))
    assert [j.job_id for j in jobs] == ["4242_0", "4242_1", "4242_2"]  # one job array
    script = (tmp_path / "study" / "jobs" / "submitit" / "4242_submission.sh").read_text()
    for line in (
        "#SBATCH --partition=gpu",
        "#SBATCH --gpus-per-node=2",
        "#SBATCH --time=90",
        "#SBATCH --array=0-2%2",
        "#SBATCH --account=lt3d",
        "#SBATCH --qos=high",
        "#SBATCH --job-name=lt3d-study",
    ):
        assert line in script.splitlines(), (line, script)
    assert (tmp_path / "study" / "jobs" / "seed1-train-centerpoint" / "command.sh").is_file()
    with pytest.raises(LT3DError, match="--slurm-extra takes key=value"):
        parse_slurm_extra(["account"])


def test_a_requeued_training_resumes(tmp_path, monkeypatch):
    """A job started again (SLURM requeues after preemption) finds the checkpoint and resumes."""
    import subprocess

    calls = []

    class Done:
        returncode = 0

    monkeypatch.setattr(subprocess, "run", lambda argv, **_: calls.append(argv) or Done())
    last = tmp_path / "last.pt"
    run_step(["train", "centerpoint", "-o", str(tmp_path)], str(tmp_path / "log.txt"), str(last))
    last.write_bytes(b"checkpoint")
    run_step(["train", "centerpoint", "-o", str(tmp_path)], str(tmp_path / "log.txt"), str(last))
    assert calls[0][-1] != "--resume" and calls[1][-1] == "--resume" and calls[1][1:3] == ["-m", "lt3d"]


def test_reproduce_refuses_bad_launcher_options_before_any_work(tmp_path, run_cli):
    for args, message in (
        (("--launcher", "cloud"), "--launcher must be one of local, submitit, submitit-local"),
        (("--launcher", "submitit-local", "--jobs", "0"), "--jobs"),
        (("--launcher", "submitit", "--slurm-extra", "qos"), "--slurm-extra takes key=value"),
    ):
        code, _, err = run_cli("reproduce", "-o", tmp_path / "study", *args)
        assert code != 0 and message in err, err
        assert not (tmp_path / "study").exists()


@pytest.mark.slow
def test_reproduce_with_local_jobs_gives_the_local_tables(tmp_path, run_cli, toy_study):
    """A toy study with --launcher submitit-local --jobs 2 whose CenterPoint training fails (its
    folder holds a last.pt that is a folder): the run stops naming that job and its log; with the
    cause gone, a second run submits only what is missing and its tables equal the local launcher's
    (``toy_study``: the same study with the local launcher).
    """
    from helpers import TOY_STUDY

    local_study, _ = toy_study
    jobs = ("reproduce", "-o", tmp_path / "jobs", *TOY_STUDY, "--launcher", "submitit-local", "--jobs", 2)
    (tmp_path / "jobs" / "runs" / "centerpoint" / "last.pt").mkdir(parents=True)
    code, _, err = run_cli(*jobs)
    assert code == 1 and "1 job(s) failed: train-centerpoint (lt3d-fuse train centerpoint" in err, err
    log = tmp_path / "jobs" / "jobs" / "train-centerpoint" / "log.txt"
    assert f"log {log}" in err and "last.pt is a folder" in log.read_text()
    assert not (tmp_path / "jobs" / "table.csv").exists()
    (tmp_path / "jobs" / "runs" / "centerpoint" / "last.pt").rmdir()
    code, _, err = run_cli(*jobs)
    assert code == 0, err
    local, mine = (local_study / "table.csv").read_text(), (tmp_path / "jobs" / "table.csv").read_text()
    assert local == mine and len(local.splitlines()) == 13
    job_dirs = sorted(p.name for p in (tmp_path / "jobs" / "jobs").iterdir() if p.name != "submitit")
    assert len(job_dirs) == 6 + 10 and "train-centerpoint_hier" in job_dirs and "detect-fcos3d-val" in job_dirs
    for name in job_dirs:
        assert (tmp_path / "jobs" / "jobs" / name / "log.txt").stat().st_size > 0
    commands = (tmp_path / "jobs" / "commands.sh").read_text()
    # The second run: one training ran as a job (five were done already in the batch, and all six
    # are listed as done again by the steps that follow), then the ten detections.
    assert commands.count("# as a job (jobs/train-") == 1 and "# as a job (jobs/train-centerpoint/)" in commands
    assert commands.count("# done already: lt3d-fuse train ") == 5 + 6
    assert commands.count("# as a job (jobs/detect-") == 10
    assert "lt3d-fuse eval " in commands

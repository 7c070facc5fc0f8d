"""The detector commands: inputs that used to train or detect silently on
wrong data are one line naming the cause, exit 1, nothing written.
"""

from __future__ import annotations

import shutil

import pytest
from helpers import FAST, error_lines


@pytest.fixture()
def world_copy(world, tmp_path):
    copy = tmp_path / "world"
    shutil.copytree(world, copy)
    return copy


@pytest.mark.slow  # the default tier stays under 3 minutes; CI's long tier runs it
def test_a_truncated_lidar_file_is_named(world_copy, run_cli, tmp_path):
    """A keyframe cut from ~500 kB to 1,003 bytes used to read as a 50-point cloud, exit 0."""
    victim = sorted((world_copy / "samples" / "LIDAR_TOP").iterdir())[0]
    victim.write_bytes(victim.read_bytes()[:1003])
    out = tmp_path / "cp.parquet"
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        "synth-tiny",
        "--dataroot",
        world_copy,
        "--split",
        "train",
        "-o",
        out,
        "--workers",
        0,
    )
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and victim.name in lines[0], err
    assert "1003 bytes is not a whole number of 20-byte point records" in lines[0] and "truncated?" in lines[0]
    assert not out.exists()
    victim.write_bytes(b"\0" * 20 * 50)  # whole records, but 50 points: far below any sweep
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        "synth-tiny",
        "--dataroot",
        world_copy,
        "--split",
        "train",
        "-o",
        out,
        "--workers",
        0,
    )
    assert code == 1 and "only 50 points" in err and victim.name in err and not out.exists()
    # The same read by a data-loader worker, in a process of its own: one line, and the process
    # ends (multiprocessing stops a daemonic worker at exit with SIGTERM and waits for it).
    import subprocess
    import sys

    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "lt3d",
            "detect",
            "centerpoint",
            "--checkpoint",
            "synth-tiny",
            "--dataroot",
            str(world_copy),
            "--split",
            "train",
            "-o",
            str(out),
            "--workers",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert done.returncode == 1 and "only 50 points" in done.stderr, done.stderr
    assert len(error_lines(done.stderr)) == 1 and "Traceback" not in done.stderr and not out.exists()


@pytest.mark.slow  # the default tier stays under 3 minutes; CI's long tier runs it
def test_training_on_a_taxonomy_the_data_does_not_have_is_refused(world, run_cli, tmp_path):
    """`train --taxonomy av2` on a nuScenes world used to train on 0 GT boxes, exit 0."""
    run = tmp_path / "run"
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "--taxonomy", "av2", "-o", run, *FAST)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1, err
    assert "hold no GT box of any class of taxonomy 'av2'" in lines[0]
    assert not (run / "last.pt").exists() and not (run / "paste_db.npz").exists()


@pytest.mark.slow  # the default tier stays under 3 minutes; CI's long tier runs it
def test_resume_survives_a_corrupt_last_checkpoint(trained, world, run_cli, tmp_path):
    """A corrupt last.pt used to end --resume in a torch traceback; the newest readable epoch
    checkpoint is used instead (said in one line), and none readable is one error line.
    """
    run = tmp_path / "cp"
    shutil.copytree(trained, run)
    (run / "last.pt").write_bytes(b"not a checkpoint")
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, "--resume", *FAST)
    assert code == 0, err
    assert "train: resume: last.pt: " in err and "resuming from epoch_2.pt" in err
    for path in run.glob("*.pt"):
        path.write_bytes(b"\0" * 10)
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, "--resume", *FAST)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "--resume: no readable checkpoint in" in lines[0], err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    "command, flags, message",
    [
        ("reproduce", ["--epochs", "0"], "--epochs must be >= 1, got 0"),
        ("reproduce", ["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
        ("reproduce", ["--scenes", "0"], "--scenes must be >= 1, got 0"),
        ("reproduce", ["--tail-boost", "nan"], "--tail-boost must be a finite number > 0"),
        ("demo", ["--scenes", "2"], "--scenes must be >= 3, got 2"),
        ("demo", ["--workers", "-1"], "--workers must be >= 0, got -1"),
    ],
)
def test_study_and_demo_options_are_checked_before_any_work(command, flags, message, run_cli, tmp_path):
    code, _, err = run_cli(command, "-o", tmp_path / "out", *flags)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize(
    "command, flags, message",
    [
        ("detect", ["--workers", "-1"], "--workers must be >= 0, got -1"),
        ("detect", ["--threads", "0"], "--threads must be >= 1, got 0"),
        ("detect", ["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
        ("detect", ["--score-threshold", "nan"], "--score-threshold must be in [0, 1], got nan"),
        ("train", ["--threads", "0"], "--threads must be >= 1, got 0"),
        ("train", ["--workers", "-2"], "--workers must be >= 0, got -2"),
        ("latefuse", ["--iou", "nan"], "invalid iou_threshold=nan"),
        ("latefuse", ["--unmatched-factor", "inf"], "invalid unmatched_factor=inf"),
        ("latefuse", ["--min-lidar-score", "2"], "invalid min_lidar_score=2.0"),
        ("calibrate", ["--step", "inf"], "--step must be a finite number > 0, got inf"),
        ("calibrate", ["--iou", "2"], "invalid iou_threshold=2.0"),
        ("detect", ["-o", "boxes.txt"], "a 3D box table is written as .parquet, .json"),
        (
            "detect2d",
            ["-o", "boxes.feather"],
            "a boxes2d table is written as .parquet or .json (a COCO detections file)",
        ),
    ],
)
def test_detector_and_late_fusion_options_are_range_checked(command, flags, message, small_tables, run_cli, tmp_path):
    """Each used to reach torch or numpy as a traceback, or to run with the value (inf step)."""
    out = tmp_path / ("out.json" if command == "calibrate" else "out.parquet")
    common = {
        "detect": [
            "detect",
            "centerpoint",
            "--checkpoint",
            "synth-tiny",
            "--dataroot",
            tmp_path / "no-world",
            "-o",
            out,
        ],
        "detect2d": [
            "detect",
            "centernet2",
            "--checkpoint",
            "synth-tiny",
            "--dataroot",
            tmp_path / "no-world",
            "-o",
            out,
        ],
        "train": ["train", "centerpoint", "--dataroot", tmp_path / "no-world", "-o", tmp_path / "run"],
        "latefuse": [
            "latefuse",
            "--lidar",
            small_tables / "lidar.parquet",
            "--boxes2d",
            small_tables / "b2d.parquet",
            "--cameras",
            small_tables / "gt" / "cameras.parquet",
            "--preset",
            "lt3d-lf",
            "-o",
            out,
        ],
        "calibrate": [
            "calibrate",
            "--lidar",
            small_tables / "lidar.parquet",
            "--boxes2d",
            small_tables / "b2d.parquet",
            "--cameras",
            small_tables / "gt" / "cameras.parquet",
            "--gt",
            small_tables / "gt",
            "-o",
            out,
        ],
    }[command]
    flags = [str(tmp_path / f) if f.startswith("boxes.") else f for f in flags]  # an output path of another format
    code, _, err = run_cli(*common, *flags)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and message in lines[0], err
    assert not out.exists() and not (tmp_path / "run").exists() and not list(tmp_path.glob("boxes.*"))


def test_a_failed_demo_leaves_nothing_that_blocks_its_rerun(run_cli, tmp_path):
    out = tmp_path / "demo-out"
    code, _, err = run_cli("demo", "-o", out, "--dataroot", tmp_path / "no-such-world")
    assert code == 1 and len(error_lines(err)) == 1, err
    assert not out.exists()


def test_an_interrupted_reproduce_step_exits_with_the_signal_status(monkeypatch, tmp_path):
    """Ctrl-C inside a step used to end reproduce as 'step failed', exit 1."""
    import signal

    from lt3d.cli import Interrupted, main
    from lt3d.study.steps import MakeWorld

    def interrupted(self, display):
        raise Interrupted(signal.SIGINT)

    monkeypatch.setattr(MakeWorld, "run", interrupted)
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "-o", str(tmp_path / "study"), "--scenes", "3"])
    assert exc.value.code == 130
    assert (tmp_path / "study" / "commands.sh").read_text().count("lt3d-fuse synth ") == 1


def test_messages_name_the_cause(run_cli, tmp_path):
    """A v1.01-train table folder is named with the --version that reads it; a JSON list that is
    not COCO says it was read as COCO and why.
    """
    root = tmp_path / "lyft"
    (root / "v1.01-train").mkdir(parents=True)
    (root / "v1.01-train" / "sample.json").write_text("[]")
    code, _, err = run_cli("gt", "--dataroot", root, "--split", "val", "-o", tmp_path / "gt")
    assert code == 1 and "its table folder is v1.01-train: pass --version v1.01-train" in err
    listed = tmp_path / "boxes.json"
    listed.write_text('[{"translation": [0, 0, 0]}]')
    code, _, err = run_cli("info", listed)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "read as COCO detections: the JSON is a list" in lines[0]
    assert "--from" not in lines[0]  # info has no --from to blame


@pytest.mark.slow  # needs the two-epoch run (trained fixture); CI's long tier runs it
@pytest.mark.parametrize(
    "damage, message",
    [
        ("last_is_folder", "last.pt is a folder, not a checkpoint"),
        ("all_empty", "last.pt: an empty file (0 bytes)"),
        ("bundled", "last.pt: inference-only weights"),
        ("other_detector", "last.pt: a pointpillars checkpoint, not centerpoint"),
    ],
)
def test_resume_says_what_a_checkpoint_file_is_before_training(damage, message, trained, world, run_cli, tmp_path):
    """Each of these used to train an epoch and then lose it, raise an IndexError traceback, or
    say "the options differ (fields: train)": now one line naming what the file is, before any
    training, and the folder as it was.
    """
    import torch

    from lt3d.detectors.engine.checkpoint import bundled_path

    run = tmp_path / "cp"
    shutil.copytree(trained, run)
    last = run / "last.pt"
    if damage == "last_is_folder":
        last.unlink()
        last.mkdir()
    elif damage == "all_empty":
        for path in run.glob("*.pt"):
            path.write_bytes(b"")
    elif damage == "bundled":
        for path in run.glob("epoch_*.pt"):
            path.unlink()
        shutil.copy(bundled_path("centerpoint", "synth-tiny"), last)
    else:
        for path in run.glob("epoch_*.pt"):
            path.unlink()
        payload = torch.load(last, weights_only=True)
        payload["detector"] = "pointpillars"
        torch.save(payload, last)
    before = sorted((p.name, p.stat().st_size if p.is_file() else -1) for p in run.iterdir())
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, "--resume", *FAST)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err and "epoch 1/" not in err
    assert sorted((p.name, p.stat().st_size if p.is_file() else -1) for p in run.iterdir()) == before


@pytest.mark.slow
def test_a_finished_run_cannot_be_extended_and_says_why(trained, world, run_cli, tmp_path):
    run = tmp_path / "cp"
    shutil.copytree(trained, run)
    fast = list(FAST)
    fast[fast.index("--epochs") + 1] = "3"
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, "--resume", *fast)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "train.epochs" in lines[0] and "cannot be extended" in lines[0], err


@pytest.mark.slow
def test_training_over_a_run_with_epoch_checkpoints_only_is_refused(trained, world, run_cli, tmp_path):
    """A folder with epoch_N.pt but no last.pt used to be trained over (its checkpoints, config
    and metrics replaced): refused, naming the newest checkpoint.
    """
    run = tmp_path / "cp"
    shutil.copytree(trained, run)
    (run / "last.pt").unlink()
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "epoch_2.pt" in lines[0] and "--resume" in lines[0], err
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before


@pytest.mark.slow
def test_a_batch_larger_than_the_split_is_refused_before_the_run_folder_exists(world, run_cli, tmp_path):
    run = tmp_path / "run"
    fast = list(FAST)
    fast[fast.index("--batch-size") + 1] = "1000"
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *fast)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "too few for batch size 1000" in lines[0], err
    assert not run.exists()


@pytest.mark.slow
def test_detect_takes_a_run_folder_as_its_checkpoint(trained, world, run_cli, tmp_path):
    """A run folder used to be "checkpoint not found": its last.pt is used; a folder without one
    is named as a folder.
    """
    out = tmp_path / "cp.parquet"
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        trained,
        "--dataroot",
        world,
        "--split",
        "val",
        "-o",
        out,
        "--workers",
        0,
    )
    assert code == 0 and out.is_file(), err
    (tmp_path / "empty_run").mkdir()
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        tmp_path / "empty_run",
        "--dataroot",
        world,
        "--split",
        "val",
        "-o",
        tmp_path / "x.parquet",
        "--workers",
        0,
    )
    assert code == 1 and "a folder without last.pt" in err and not (tmp_path / "x.parquet").exists(), err

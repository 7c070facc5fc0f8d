"""Hardening II (#29) for the detector commands: inputs that used to train or detect silently on
wrong data are one line naming the cause, exit 1, nothing written."""

from __future__ import annotations

import shutil

import pytest

from conftest import FAST, error_lines


@pytest.fixture()
def world_copy(world, tmp_path):
    copy = tmp_path / "world"
    shutil.copytree(world, copy)
    return copy


def test_a_truncated_lidar_file_is_named(world_copy, run_cli, tmp_path):
    """A keyframe cut from ~500 kB to 1,003 bytes used to read as a 50-point cloud, exit 0."""
    victim = sorted((world_copy / "samples" / "LIDAR_TOP").iterdir())[0]
    victim.write_bytes(victim.read_bytes()[:1003])
    out = tmp_path / "cp.parquet"
    code, _, err = run_cli("detect", "centerpoint", "--checkpoint", "synth-tiny", "--dataroot", world_copy,
                           "--split", "train", "-o", out, "--workers", 0)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and victim.name in lines[0], err
    assert "1003 bytes is not a whole number of 20-byte point records" in lines[0] and "truncated?" in lines[0]
    assert not out.exists()
    victim.write_bytes(b"\0" * 20 * 50)  # whole records, but 50 points: far below any sweep
    code, _, err = run_cli("detect", "centerpoint", "--checkpoint", "synth-tiny", "--dataroot", world_copy,
                           "--split", "train", "-o", out, "--workers", 0)
    assert code == 1 and "only 50 points" in err and victim.name in err and not out.exists()


def test_training_on_a_taxonomy_the_data_does_not_have_is_refused(world, run_cli, tmp_path):
    """`train --taxonomy av2` on a nuScenes world used to train on 0 GT boxes, exit 0."""
    run = tmp_path / "run"
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "--taxonomy", "av2", "-o", run, *FAST)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1, err
    assert "hold no GT box of any class of taxonomy 'av2'" in lines[0]
    assert not (run / "last.pt").exists() and not (run / "paste_db.npz").exists()

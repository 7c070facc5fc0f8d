"""lt3d.study.seeds' bookkeeping: a cut training is resumed, not scored, and the training time
it records survives a re-run. The oracles are hand-made checkpoints and a hand-summed CSV.
"""

from pathlib import Path

import pytest
import torch


@pytest.fixture(scope="module")
def seeds():
    from lt3d.study import seeds

    return seeds


def _checkpoint(path: Path, epoch: int, epochs: int) -> None:
    torch.save({"model": {}, "epoch": epoch, "config": {"train": {"epochs": epochs}}}, path)


def test_training_state_tells_none_cut_and_finished(seeds, tmp_path):
    assert seeds.training_state(tmp_path) == "none"
    _checkpoint(tmp_path / "epoch_2.pt", 2, 6)
    assert seeds.training_state(tmp_path) == "cut"  # an epoch file without last.pt
    _checkpoint(tmp_path / "last.pt", 2, 6)
    assert seeds.training_state(tmp_path) == "cut"
    _checkpoint(tmp_path / "last.pt", 6, 6)
    assert seeds.training_state(tmp_path) == "finished"
    (tmp_path / "last.pt").write_bytes(b"cut mid-write")
    assert seeds.training_state(tmp_path) == "cut"


def test_training_seconds_adds_the_segments_of_a_resumed_run(seeds, tmp_path):
    assert seeds.training_seconds(tmp_path) != seeds.training_seconds(tmp_path)  # NaN: no metrics.csv
    rows = [
        "step,epoch,wall_s",
        "1,1,1.0",
        "2,1,2.5",
        "3,2,10.0",  # first process: 10 s
        "4,3,0.5",
        "5,3,7.0",
    ]  # resumed: counts from 0 again, 7 s
    (tmp_path / "metrics.csv").write_text("\n".join(rows) + "\n")
    assert seeds.training_seconds(tmp_path) == 17


def test_mean_sd_is_the_sample_sd_and_one_seed_has_none(seeds):
    # 0.1, 0.2, 0.4: mean 0.7/3; deviations -0.1333, -0.0333, 0.1667; sum of squares 0.04667 / 2
    # -> sd 0.15275 (by hand).
    assert seeds.mean_sd([0.1, 0.2, 0.4]) == "0.233 ± 0.153"
    assert seeds.mean_sd([0.5, float("nan")]) == "0.500 (one seed)"  # a NaN (no GT) is left out
    assert seeds.mean_sd([float("nan")]) == "n/a"


def test_tables_are_written_for_the_seeds_done_so_far(seeds, tmp_path):
    row0 = {"seed": 0, "threads": 2, "train_s": 100, "wall_s": 0, "Many": 0.5, "All": 0.3}
    md = seeds.write_tables(tmp_path, "centerpoint", "small", [row0])
    assert "seeds 0 " in md and "0.500 (one seed)" in md and "±" not in md
    row1 = dict(row0, seed=1, train_s=120, Many=0.7, All=0.5)
    md = seeds.write_tables(tmp_path, "centerpoint", "small", [row0, row1])
    # Many: mean 0.6, sd sqrt(((-0.1)^2 + 0.1^2) / 1) = 0.1414
    assert "seeds 0,1 " in md and "0.600 ± 0.141" in md and "0: 100, 1: 120" in md
    assert (tmp_path / "seeds.csv").read_text().splitlines() == [
        "seed,threads,train_s,wall_s,Many,All",
        "0,2,100,0,0.5,0.3",
        "1,2,120,0,0.7,0.5",
    ]
    assert (tmp_path / "seeds.md").read_text() == md


@pytest.mark.slow  # reads the toy study's trainings; CI's long tier runs it
def test_a_finished_seed_is_detected_scored_and_tabled_not_retrained(seeds, toy_study, tmp_path):
    import json
    import shutil

    study, _ = toy_study
    out = tmp_path / "seeds"
    run = out / "centerpoint-tiny" / "seed0" / "train"
    shutil.copytree(study / "runs" / "centerpoint", run)  # one finished epoch of the study's world
    before = sorted(p.name for p in run.iterdir())
    md = seeds.run_seeds(study / "world", "centerpoint", "tiny", [0], out, threads=1)
    assert sorted(p.name for p in run.iterdir()) == before  # not retrained
    # The oracle: the study's own evaluation of the same run on the same test split.
    want = json.loads((study / "eval" / "04_centerpoint_test" / "metrics_summary.json").read_text())
    rows = (out / "centerpoint-tiny" / "seeds.csv").read_text().splitlines()
    header, values = rows[0].split(","), rows[1].split(",")
    got = dict(zip(header, values))
    assert len(rows) == 2 and got["seed"] == "0"
    for group in seeds.GROUPS:
        assert abs(float(got[group]) - want["lt3d"]["groups"][group]["0"]) < 1e-9, group
    assert abs(float(got["NDS"]) - want["nd_score"]) < 1e-9
    assert "one seed (no spread yet)" in md and (out / "gt_test" / "gt.parquet").is_file()

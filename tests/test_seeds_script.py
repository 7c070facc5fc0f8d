"""scripts/seeds.py's bookkeeping: a cut training is resumed, not scored, and the training time
it records survives a re-run. The oracles are hand-made checkpoints and a hand-summed CSV."""

import importlib.util
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "seeds.py"


@pytest.fixture(scope="module")
def seeds():
    spec = importlib.util.spec_from_file_location("seeds_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
    rows = ["step,epoch,wall_s", "1,1,1.0", "2,1,2.5", "3,2,10.0",  # first process: 10 s
            "4,3,0.5", "5,3,7.0"]  # resumed: counts from 0 again, 7 s
    (tmp_path / "metrics.csv").write_text("\n".join(rows) + "\n")
    assert seeds.training_seconds(tmp_path) == 17

"""The study's steps do what their command lines do: each kind of step is run both ways, by its
library call (``step.run``) and as the ``lt3d-fuse`` command it records (``step.argv()``, run by the
CLI, the oracle), into two folders whose outputs must agree: the same files, the same table rows
and metadata, the same report figures (timings aside).
"""

import json
from collections.abc import Callable
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from lt3d.study.steps import (
    Calibrate,
    Compare,
    Detect,
    EnsembleTables,
    Evaluate,
    Evaluate2D,
    ExportGT,
    Fuse,
    MakeWorld,
    StudyDisplay,
    Sweep,
    Train,
)


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if "time" not in k and k != "wall_s"}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def assert_same_outputs(a: Path, b: Path) -> None:
    """Two output trees (a file or a folder each) hold the same results."""
    if a.is_file():
        pairs = [(a, b)]
    else:
        names_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
        names_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
        assert names_a == names_b and names_a
        pairs = [(a / name, b / name) for name in names_a]
    for x, y in pairs:
        if x.suffix == ".parquet":
            tx, ty = pq.read_table(x), pq.read_table(y)
            assert tx.equals(ty), x.name
            meta_x, meta_y = tx.schema.metadata or {}, ty.schema.metadata or {}
            assert meta_x.keys() == meta_y.keys(), x.name
            for key in meta_x:
                if meta_x[key].startswith((b"[", b"{")):
                    assert _without_timings(json.loads(meta_x[key])) == _without_timings(json.loads(meta_y[key])), key
                else:
                    assert meta_x[key] == meta_y[key], key
        elif x.suffix == ".json":
            assert _without_timings(json.loads(x.read_text())) == _without_timings(json.loads(y.read_text())), x.name
        else:  # text, figures, a world's sensor files
            assert x.read_bytes() == y.read_bytes(), x.name


def run_both_ways(make: Callable[[Path], object], tmp_path: Path, run_cli) -> None:
    """``make(folder)``: the step writing under ``folder``; run as a library call and as its command."""
    by_library, by_command = make(tmp_path / "library"), make(tmp_path / "command")
    by_library.run(StudyDisplay())
    code, _, err = run_cli(*by_command.argv())
    assert code == 0, err
    assert by_library.done.exists() and by_command.done.exists()
    assert_same_outputs(_output_of(by_library), _output_of(by_command))


def _output_of(step) -> Path:
    """The step's output: the file it writes, or the folder its done-file is in."""
    return step.done if step.done.suffix == ".parquet" or isinstance(step, Calibrate) else step.done.parent


@pytest.fixture(scope="module")
def fused_inputs(small_tables, tmp_path_factory):
    """small_tables' detections and GT, and the lt3d-lf preset's calibration as a file (one fitted
    on these samples would be refused: fusing them would tune on the evaluated split).
    """
    from lt3d.fusion import Calibration

    calibration = tmp_path_factory.mktemp("calibration") / "calib.json"
    calibration.write_text(json.dumps(Calibration.from_preset("lt3d-lf").to_json()))
    return small_tables, calibration


@pytest.mark.parametrize(
    "kind",
    [
        "filter",
        "rescore",
        "latefuse",
        "calibrate",
        "calibrate-ijcv",
        "ensemble",
        "eval",
        "eval-bootstrap",
        "compare",
        "sweep",
    ],
)
def test_a_fusion_or_evaluation_step_makes_what_its_command_makes(kind, fused_inputs, tmp_path, run_cli):
    root, calibration = fused_inputs
    lidar, rgb, b2d, gt = root / "lidar.parquet", root / "rgb.parquet", root / "b2d.parquet", root / "gt"
    cams = gt / "cameras.parquet"
    makers = {
        "filter": lambda d: Fuse("filter", lidar, d / "f.parquet", rgb=rgb, radius_m=2.0),
        "rescore": lambda d: Fuse("rescore", lidar, d / "r.parquet", boxes2d=b2d, cameras=cams),
        "latefuse": lambda d: Fuse(
            "latefuse", lidar, d / "l.parquet", boxes2d=b2d, cameras=cams, calibration=calibration
        ),
        "calibrate": lambda d: Calibrate(lidar, b2d, cams, gt, d / "calib.json"),
        "calibrate-ijcv": lambda d: Calibrate(lidar, b2d, cams, gt, d / "calib.json", preset="lt3d-lf-ijcv"),
        "ensemble": lambda d: EnsembleTables((lidar, rgb), d / "e.parquet"),
        "eval": lambda d: Evaluate(gt, lidar, d / "eval", ranges_m=(0.0, 20.0, 50.0)),
        "eval-bootstrap": lambda d: Evaluate(gt, lidar, d / "eval", bootstrap=20, plots=False),
        "compare": lambda d: Compare(gt, (lidar, rgb), ("base", "row"), d / "compare", 20),
        "sweep": lambda d: Sweep(lidar, rgb, gt, d / "sweep", (1.0, 4.0), 0),
    }
    run_both_ways(makers[kind], tmp_path, run_cli)


def test_an_export_and_a_2d_evaluation_make_what_their_commands_make(world, tmp_path, run_cli):
    run_both_ways(lambda d: ExportGT(world, "val", d / "gt"), tmp_path / "gt", run_cli)
    gt = tmp_path / "gt" / "library" / "gt"
    from lt3d.sim.detectors import World, simulate_2d
    from lt3d.tables import write_parquet
    from lt3d.tables.gt_dir import read_gt_dir

    truth = read_gt_dir(gt)
    boxes2d = simulate_2d(World(gt=truth.gt, frames=truth.frames, cameras=truth.cameras, bike_racks=truth.bike_racks))
    write_parquet(boxes2d, tmp_path / "b2d.parquet")
    run_both_ways(lambda d: Evaluate2D(gt, tmp_path / "b2d.parquet", d / "eval2d"), tmp_path / "eval2d", run_cli)


def test_a_world_step_makes_the_world_its_command_makes(tmp_path, run_cli):
    run_both_ways(lambda d: MakeWorld(d / "world", 2, 2, 5, 0.5, 0), tmp_path, run_cli)


@pytest.mark.slow  # two short trainings and a detection; CI's long tier runs it
def test_a_training_and_a_detection_make_what_their_commands_make(world, tmp_path, run_cli):
    import torch

    settings = (("hierarchy", True), ("train.epochs", 1), ("train.samples_per_epoch", 4), ("train.batch_size", 2))
    trains = {
        way: Train("centerpoint", world, tmp_path / way / "run", "tiny", 3, 0, settings=settings)
        for way in ("library", "command")
    }
    trains["library"].run(StudyDisplay())
    code, _, err = run_cli(*trains["command"].argv())
    assert code == 0, err
    weights = [torch.load(t.checkpoint, map_location="cpu", weights_only=True)["model"] for t in trains.values()]
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    checkpoint = trains["library"].checkpoint
    run_both_ways(lambda d: Detect("centerpoint", checkpoint, world, "val", d / "det.parquet", 0), tmp_path, run_cli)

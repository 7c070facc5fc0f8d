"""Defaults that guess right (#28): ``eval`` picks the protocol from the labels, says which, and a
mismatch names a fix that works, with what a relabel would drop.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from lt3d.sim.detectors import simulate_lidar, simulate_world
from lt3d.tables import write_parquet
from lt3d.tables.gt_dir import GTDir, write_gt_dir
from lt3d.taxonomy import load_taxonomy


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """An LT3D GT_DIR with the raw nuScenes ``category`` column (as ``lt3d-fuse gt`` exports it),
    LT3D predictions, and the same predictions as a 10-class nuScenes results JSON.
    """
    from lt3d.convert.relabel import relabel

    root = tmp_path_factory.mktemp("protocol")
    world = simulate_world(n_samples=12, seed=5)
    tax = load_taxonomy("nuscenes-lt3d")
    raw_of = {}
    for raw, cls in tax.category_map.items():
        raw_of.setdefault(cls, raw)
    gt = world.gt.with_column("category", np.array([raw_of[c] for c in world.gt.col("label")], dtype=object))
    write_gt_dir(root / "gt", GTDir(gt, world.frames, world.cameras, world.bike_racks))
    lidar = simulate_lidar(world, max_per_sample=150)
    write_parquet(lidar, root / "lt3d.parquet")
    ten, _ = relabel(lidar, load_taxonomy("nuscenes"))
    from lt3d.convert.nuscenes_json import write_nuscenes_results

    write_nuscenes_results(replace(ten, provenance=()), root / "ten.json")
    return root


def _summary(out):
    return json.loads((out / "metrics_summary.json").read_text())


def test_ten_class_results_json_is_scored_by_the_nuscenes_protocol(case, run_cli, tmp_path):
    code, out, err = run_cli(
        "eval", "--gt", case / "gt", "--pred", case / "ten.json", "-o", tmp_path / "a", "-q", "--plots", "none"
    )
    assert code == 0, err
    assert "eval: protocol nuscenes (the predictions use the devkit's 10 nuScenes classes" in out
    inferred = _summary(tmp_path / "a")
    assert inferred["cfg"]["name"] == "nuscenes" and inferred["lt3d"]["protocol_inferred"]
    code, named, err = run_cli(
        "eval",
        "--gt",
        case / "gt",
        "--pred",
        case / "ten.json",
        "-o",
        tmp_path / "b",
        "-q",
        "--plots",
        "none",
        "--protocol",
        "nuscenes",
    )
    assert code == 0, err
    assert "eval: protocol" not in named
    assert _summary(tmp_path / "b")["label_aps"] == inferred["label_aps"]  # the same scoring as asked for by name


def test_lt3d_predictions_are_scored_by_the_lt3d_protocol(case, run_cli, tmp_path):
    code, out, err = run_cli(
        "eval", "--gt", case / "gt", "--pred", case / "lt3d.parquet", "-o", tmp_path / "a", "-q", "--plots", "none"
    )
    assert code == 0, err
    assert "eval: protocol nuscenes-lt3d" in out and _summary(tmp_path / "a")["cfg"]["name"] == "nuscenes-lt3d"


def test_a_mismatch_names_the_protocol_that_fits_and_what_a_relabel_drops(case, run_cli, tmp_path):
    labels = json.loads((case / "ten.json").read_text())["results"]
    pedestrians = sum(b["detection_name"] == "pedestrian" for boxes in labels.values() for b in boxes)
    total = sum(len(boxes) for boxes in labels.values())
    assert pedestrians > 0
    code, _, err = run_cli(
        "eval",
        "--gt",
        case / "gt",
        "--pred",
        case / "ten.json",
        "-o",
        tmp_path / "a",
        "--protocol",
        "nuscenes-lt3d",
        "-q",
    )
    assert code == 1 and not (tmp_path / "a").exists()
    line = err.strip().splitlines()[-1]
    assert "labels not in protocol 'nuscenes-lt3d' (pedestrian)" in line and "--protocol nuscenes" in line
    assert f"drops every pedestrian ({pedestrians})" in line and f"of {total} boxes" in line
    assert "--taxonomy" not in line  # no option the user did not pass is blamed
    # The relabel the message proposes runs, and keeps what it said.
    code, out, err = run_cli(
        "convert", case / "ten.json", "--to-taxonomy", "nuscenes-lt3d", "-o", tmp_path / "r.parquet"
    )
    assert code == 0, err
    from lt3d.tables import read_parquet

    assert f"keeps {len(read_parquet(tmp_path / 'r.parquet'))} of {total} boxes" in line


def test_the_library_infers_too(case):
    import lt3d

    gt = lt3d.read_gt(case / "gt")
    report = lt3d.evaluate(gt.gt, lt3d.read_table(case / "ten.json"), frames=gt.frames, bike_racks=gt.bike_racks)
    assert report.protocol == "nuscenes" and "10 nuScenes classes" in report.summary["lt3d"]["protocol_inferred"]

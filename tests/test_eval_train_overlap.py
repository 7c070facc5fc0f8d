"""Held-out science: the training-overlap guard of eval and eval2d, fed by detect's provenance.

The situation the guard exists for (the held-out issue): weights trained on one world's train
split, scored on another world of the same seed whose scenes include those train scenes.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import WORLD, error_lines

from lt3d.data.synth import generate
from lt3d.tables import read_parquet, write_parquet
from lt3d.tables.provenance import samples_digest


@pytest.fixture(scope="module")
def bigger_world(tmp_path_factory):
    """The detector fixtures' world with twice the scenes (same seed): its first train scene is
    the one the ``trained`` run saw; its val scene is the same held-out scene; it adds a test scene.
    """
    root = tmp_path_factory.mktemp("bigger")
    generate(root, replace(WORLD, scenes=4, splits=(2, 1, 1)))
    return root


@pytest.fixture(scope="module")
def detected(bigger_world, trained, tmp_path_factory):
    """The trained run's detections and GT_DIRs on the bigger world's train and test splits."""
    from lt3d.cli import main

    out = tmp_path_factory.mktemp("detected")
    for split in ("train", "test"):
        for args in (
            [
                "detect",
                "centerpoint",
                "--checkpoint",
                str(trained / "last.pt"),
                "--dataroot",
                str(bigger_world),
                "--split",
                split,
                "-o",
                str(out / f"cp_{split}.parquet"),
                "--workers",
                "0",
            ],
            ["gt", "--dataroot", str(bigger_world), "--split", split, "-o", str(out / f"gt_{split}")],
        ):
            try:
                main(args)
            except SystemExit as exc:
                assert not exc.code
    return out


def _trained_samples(trained) -> set[str]:
    import torch

    return set(torch.load(trained / "last.pt", weights_only=True)["train_samples"])


@pytest.mark.e2e
def test_detect_records_the_training_samples(detected, trained):
    provenance = read_parquet(detected / "cp_test.parquet").provenance
    record = provenance[-1]["training"]
    tokens = _trained_samples(trained)
    assert record["detector"] == "centerpoint" and record["num_samples"] == len(tokens) == 4
    assert set(record["samples"]) == tokens
    import hashlib

    assert record["samples_sha256"] == hashlib.sha256("\n".join(sorted(tokens)).encode()).hexdigest()


@pytest.mark.e2e
def test_eval_refuses_a_world_of_the_same_seed_that_holds_the_training_scenes(detected, trained, tmp_path, run_cli):
    gt_train = set(pq.read_table(detected / "gt_train" / "frames.parquet").column("sample_token").to_pylist())
    assert _trained_samples(trained) <= gt_train  # the situation: same seed, another size
    out = tmp_path / "eval"
    code, _, err = run_cli(
        "eval", "--gt", detected / "gt_train", "--pred", detected / "cp_train.parquet", "-o", out, "--no-plots", "-q"
    )
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and lines[0].startswith("error: eval: detector centerpoint"), err
    assert "4 of the 8 evaluated GT samples" in lines[0] and "--allow-train-overlap" in lines[0]
    assert str(trained / "last.pt") in lines[0] and not out.exists()
    code, _, err = run_cli(
        "eval",
        "--gt",
        detected / "gt_train",
        "--pred",
        detected / "cp_train.parquet",
        "-o",
        out,
        "--no-plots",
        "-q",
        "--allow-train-overlap",
    )
    assert code == 0, err
    (record,) = json.loads((out / "metrics_summary.json").read_text())["lt3d"]["training_overlap"]
    assert record["num_overlapping"] == 4 and set(record["overlapping_samples"]) == _trained_samples(trained)


@pytest.mark.e2e
def test_eval_accepts_held_out_scenes(detected, tmp_path, run_cli):
    out = tmp_path / "eval"
    code, _, err = run_cli(
        "eval", "--gt", detected / "gt_test", "--pred", detected / "cp_test.parquet", "-o", out, "--no-plots", "-q"
    )
    assert code == 0, err
    (record,) = json.loads((out / "metrics_summary.json").read_text())["lt3d"]["training_overlap"]
    assert record["num_overlapping"] == 0 and record["num_train_samples"] == 4


@pytest.mark.e2e
def test_a_fused_table_still_knows_its_detectors(detected, tmp_path, run_cli):
    """The filter keeps the LiDAR table's provenance; with the LiDAR table as its own RGB
    evidence, the evidence's training record is carried too. Both make the guard refuse.
    """
    fused = tmp_path / "fused.parquet"
    code, _, err = run_cli(
        "filter",
        "--lidar",
        detected / "cp_train.parquet",
        "--rgb",
        detected / "cp_train.parquet",
        "--radius",
        2,
        "-o",
        fused,
    )
    assert code == 0, err
    provenance = read_parquet(fused).provenance
    entry = next(p for p in reversed(provenance) if "stage" in p)  # the last entry is the command's inputs
    assert entry["stage"] == "filter" and entry["evidence_training"][0]["detector"] == "centerpoint"
    assert provenance[-1]["tool"] == "lt3d-fuse filter" and set(provenance[-1]["inputs"]) == {"lidar", "rgb"}
    code, _, err = run_cli(
        "eval", "--gt", detected / "gt_train", "--pred", fused, "-o", tmp_path / "e", "--no-plots", "-q"
    )
    assert code == 1 and "detector centerpoint" in err and "--allow-train-overlap" in err


def _edited(detected, tmp_path, edit) -> str:
    table = read_parquet(detected / "cp_test.parquet")
    provenance = [dict(p) for p in table.provenance]
    provenance[-1] = {**provenance[-1], "training": edit(dict(provenance[-1]["training"]))}
    path = tmp_path / "edited.parquet"
    write_parquet(replace(table, provenance=tuple(provenance)), path)
    return str(path)


@pytest.mark.e2e
@pytest.mark.parametrize(
    "edit, why",
    [
        (lambda r: {**r, "samples": r["samples"][1:]}, "counts 4 samples but lists 3"),
        (lambda r: {**r, "samples": [], "num_samples": 4}, "counts 4 samples but lists 0"),
        (lambda r: {**r, "samples": ["x"] + r["samples"][1:]}, "samples_sha256 does not match"),
        (lambda r: {k: v for k, v in r.items() if k != "samples"}, "missing or malformed"),
    ],
)
def test_a_hand_edited_training_record_fails_closed(detected, tmp_path, run_cli, edit, why):
    """Even on held-out GT: an edited record cannot prove the samples are held out."""
    pred = _edited(detected, tmp_path, edit)
    code, _, err = run_cli(
        "eval", "--gt", detected / "gt_test", "--pred", pred, "-o", tmp_path / "e", "--no-plots", "-q"
    )
    assert code == 1 and "was edited" in err and why in err, err


def test_eval2d_refuses_samples_its_detector_trained_on(small_tables, tmp_path, run_cli):
    """A 2D table whose training record lists GT samples; eval2d refuses, then records them."""
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.tables.gt_dir import read_gt_dir, write_gt_dir
    from lt3d.tables.provenance import training_record

    gt_dir = read_gt_dir(small_tables / "gt")
    gt_dir = replace(gt_dir, gt2d=project_gt_2d(gt_dir.gt, gt_dir.cameras))
    write_gt_dir(tmp_path / "gt", gt_dir)
    samples = list(gt_dir.frames.sample_list())
    b2d = read_parquet(small_tables / "b2d.parquet")
    record = training_record("centernet2", "ck.pt", "0" * 64, samples[:2])
    write_parquet(b2d.with_provenance({"tool": "detect", "training": record}), tmp_path / "b2d.parquet")
    code, _, err = run_cli(
        "eval2d", "--gt", tmp_path / "gt", "--pred", tmp_path / "b2d.parquet", "-o", tmp_path / "e", "--no-plots", "-q"
    )
    assert code == 1 and "error: eval2d: detector centernet2 (checkpoint ck.pt)" in err
    assert f"2 of the {len(samples)} evaluated GT samples" in err
    code, _, err = run_cli(
        "eval2d",
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "b2d.parquet",
        "-o",
        tmp_path / "e",
        "--no-plots",
        "-q",
        "--allow-train-overlap",
    )
    assert code == 0, err
    (rec,) = json.loads((tmp_path / "e" / "metrics_summary.json").read_text())["training_overlap"]
    assert rec["num_overlapping"] == 2 and rec["overlapping_samples"] == sorted(samples[:2])
    assert record["samples_sha256"] == samples_digest(samples[:2]) and np.all(rec["num_train_samples"] == 2)


def test_evaluate_refuses_and_records_overlap_from_the_library(small_tables):
    """The guard in the library (what the CLI calls), on simulated tables: a training record that
    lists two GT samples is refused, --allow-train-overlap records them; a record of other
    samples passes; a fused table carries its evidence's record.
    """
    from lt3d.errors import LT3DError
    from lt3d.eval import evaluate
    from lt3d.fusion import Evidence, Filter
    from lt3d.tables.gt_dir import read_gt_dir
    from lt3d.tables.provenance import training_record

    gt = read_gt_dir(small_tables / "gt")
    samples = list(gt.frames.sample_list())
    lidar = read_parquet(small_tables / "lidar.parquet")

    def trained_on(table, tokens):
        return table.with_provenance(
            {"tool": "detect", "training": training_record("centerpoint", "ck.pt", "0" * 64, tokens)}
        )

    overlapping = trained_on(lidar, samples[:2])
    with pytest.raises(LT3DError, match=f"2 of the {len(samples)} evaluated GT samples"):
        evaluate(gt.gt, overlapping, "nuscenes-lt3d", frames=gt.frames, bike_racks=gt.bike_racks)
    report = evaluate(
        gt.gt, overlapping, "nuscenes-lt3d", frames=gt.frames, bike_racks=gt.bike_racks, allow_train_overlap=True
    )
    (rec,) = report.summary["lt3d"]["training_overlap"]
    assert rec["overlapping_samples"] == sorted(samples[:2]) and rec["num_train_samples"] == 2
    held_out = trained_on(lidar, ["another-sample"])
    report = evaluate(gt.gt, held_out, "nuscenes-lt3d", frames=gt.frames, bike_racks=gt.bike_racks)
    assert report.summary["lt3d"]["training_overlap"][0]["num_overlapping"] == 0
    # The RGB evidence's detector trained on the evaluated samples: the filtered table says so.
    rgb = trained_on(read_parquet(small_tables / "rgb.parquet"), samples)
    fused = Filter.from_preset("nuscenes-lt3d", radius_m=4.0)(lidar, Evidence(rgb=rgb)).table
    with pytest.raises(LT3DError, match="detector centerpoint"):
        evaluate(gt.gt, fused, "nuscenes-lt3d", frames=gt.frames, bike_racks=gt.bike_racks)

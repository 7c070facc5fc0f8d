"""The quick start's main job end to end, at a small size: bundled detectors, and simulated ones."""

import json

import pytest

# The quick start's whole chain: CI's long tier (the README's first command runs it at full size).
pytestmark = pytest.mark.e2e


def test_demo_runs_the_bundled_detectors_end_to_end(tmp_path, run_cli, monkeypatch):
    monkeypatch.setenv("LT3D_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "demo"
    args = ("--scenes", 3, "--samples-per-scene", 3, "--workers", 0)
    code, stdout, err = run_cli("demo", "-o", out, *args)
    assert code == 0, err
    assert "bundled synth-tiny" in stdout and "filter radius chosen on val" in stdout
    assert "held-out test samples" in stdout
    assert "CenterNet2-lite 2D AP@0.5" in stdout
    summary = json.loads((out / "demo_summary.json").read_text())
    assert summary["detectors"] == "bundled synth-tiny tiny detectors"
    rows = summary["results"]
    assert "CenterPoint (LiDAR)" in rows and "FCOS3D (RGB)" in rows
    assert sum("groups" in v for v in rows.values()) == 7
    assert all(set(v["groups"]) == {"Many", "Medium", "Few", "All"} for v in rows.values() if "groups" in v)
    lidar = rows["CenterPoint (LiDAR)"]["groups"]["Many"]["0"]
    assert 0.0 < lidar <= 1.0  # trained weights find cars on a world they never saw
    fused = [v for k, v in rows.items() if k.endswith("+ rescore") and "filter" in k][0]["groups"]["All"]["0"]
    late = [v for k, v in rows.items() if k.endswith("+ late fusion (calibrated on val)") and "filter" not in k][0][
        "groups"
    ]["All"]["0"]
    assert 0.0 <= late <= 1.0 and late != rows["CenterPoint (LiDAR)"]["groups"]["All"]["0"]
    assert json.loads((out / "latefusion_calibration.json").read_text())["method"] == "coordinate"
    assert fused != rows["CenterPoint (LiDAR)"]["groups"]["All"]["0"]  # the fusion stages changed the scores
    for path in (
        "gt_test/gt.parquet",
        "gt_test/gt2d.parquet",
        "detections/lidar_test.parquet",
        "detections/rgb_val.parquet",
        "detections/boxes2d_test.parquet",
        "sweep/sweep.csv",
        "sample.png",
        "eval/centernet2_2d/metrics_summary.json",
        "eval/lidar_filter_rescore/metrics_summary.json",
        "eval/lidar_filter_rescore/plots/ap_by_class.png",
        "eval/lidar/plots/ap_by_class.png",
        "eval/rgb/plots/ap_by_class.png",
    ):  # plots for every evaluation
        assert (out / path).is_file(), path
    assert not (out / "eval" / "rgb" / "plots" / "car_pr.png").exists()  # the summary set only
    import pyarrow.parquet as pq

    test_samples = set(pq.read_table(out / "gt_test" / "frames.parquet").column("sample_token").to_pylist())
    lidar_test = pq.read_table(out / "detections" / "lidar_test.parquet")
    assert lidar_test.num_rows > 0 and set(lidar_test.column("sample_token").to_pylist()) <= test_samples
    # Held out: no evaluated sample is one the bundled weights trained on. Checked here from the
    # checkpoints themselves, independently of the guard, and the guard's records agree.
    import torch

    from lt3d.detectors.engine.checkpoint import bundled_path

    for det in ("centerpoint", "fcos3d", "centernet2"):
        trained_on = set(torch.load(bundled_path(det, "synth-tiny"), weights_only=True)["train_samples"])
        assert len(trained_on) == 640 and not trained_on & test_samples, det
    tune_samples = set(pq.read_table(out / "gt_val" / "frames.parquet").column("sample_token").to_pylist())
    assert not tune_samples & test_samples
    records = [r for rows_ in summary["training_overlap"].values() for r in rows_]
    assert {r["detector"] for r in records} >= {"centerpoint", "fcos3d", "centernet2"}
    assert all(r["num_overlapping"] == 0 and r["num_train_samples"] == 640 for r in records)
    fused_report = json.loads((out / "eval" / "lidar_filter_rescore" / "metrics_summary.json").read_text())
    assert abs(fused_report["lt3d"]["groups"]["All"]["0"] - fused) < 1e-12  # the table shows the report's value
    # All at LCA 0 is the mean AP over the classes with val GT; over all 18 (AP 0 without GT) it is mean_ap.
    with_gt = [c for c, n in fused_report["lt3d"]["num_gt"].items() if n > 0]
    assert abs(sum(fused_report["mean_dist_aps"][c] for c in with_gt) / len(with_gt) - fused) < 1e-12
    assert abs(fused_report["lt3d"]["groups_ap0"]["All"]["0"] - fused_report["mean_ap"]) < 1e-12
    assert 0.0 <= fused_report["nd_score"] <= 1.0
    provenance = json.loads(
        __import__("pyarrow.parquet", fromlist=["x"])
        .read_schema(out / "detections" / "rgb_val.parquet")
        .metadata[b"lt3d.provenance"]
    )
    assert provenance[-1]["detector"] == "fcos3d" and "synth-tiny" in provenance[-1]["checkpoint"]
    code, _, err = run_cli("demo", "-o", out)
    assert code == 1 and "not empty" in err
    # The same parameters reuse the cached world (the cache lookup the demo makes, called directly:
    # a second whole demo cost CI's long tier ~50 s for this one check).
    from lt3d.cli.demo_cmd import DEMO_IMAGE_SCALE, DEMO_SWEEPS, cached_world
    from lt3d.data.synth import SynthConfig

    world = tmp_path / "cache" / "worlds"
    (stamp,) = [p / "world.json" for p in world.iterdir()]
    before = stamp.stat().st_mtime_ns
    said = []
    again = cached_world(
        SynthConfig(scenes=3, samples_per_scene=3, seed=0, sweeps=DEMO_SWEEPS, image_scale=DEMO_IMAGE_SCALE, workers=2),
        said.append,
    )
    assert again == stamp.parent and said == [f"reusing the cached world {again}"]
    assert stamp.stat().st_mtime_ns == before and len(list(world.iterdir())) == 1


def test_demo_with_simulated_detectors(tmp_path, run_cli, monkeypatch):
    monkeypatch.setenv("LT3D_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "demo"
    code, stdout, err = run_cli(
        "demo", "-o", out, "--scenes", 3, "--samples-per-scene", 4, "--workers", 1, "--simulated"
    )
    assert code == 0, err
    assert "simulated detectors" in stdout
    # stderr is not a terminal here: one line per stage as it happens, numbered, with the time.
    stages = [line for line in err.splitlines() if line.startswith("demo: [")]
    assert len(stages) >= 10 and stages[0].startswith("demo: [1/") and "(+" in stages[-1]
    assert any("evaluating" in line for line in stages) and err.rstrip().splitlines()[-1].startswith("demo: done in")
    summary = json.loads((out / "demo_summary.json").read_text())["results"]
    assert len(summary) == 7 and "LiDAR (simulated)" in summary
    alls = [v["groups"]["All"]["0"] for v in summary.values()]
    assert all(0.0 < a <= 1.0 for a in alls) and len(set(alls)) == 7  # every stage changes the result
    code, _, err = run_cli("demo", "-o", tmp_path / "x", "--simulated", "--train")
    assert code == 1 and "exclude each other" in err


def test_demo_on_a_given_dataroot(world, tmp_path, run_cli, monkeypatch):
    """--dataroot: the demo runs on an existing nuScenes-format dataset (here a synthetic one)
    instead of generating a world, and leaves the dataset untouched.
    """
    monkeypatch.setenv("LT3D_CACHE_DIR", str(tmp_path / "cache"))
    before = sorted(p.relative_to(world) for p in world.rglob("*"))
    out = tmp_path / "demo"
    # The fixture world has train and val scenes only: tune on train, report on val.
    code, stdout, err = run_cli(
        "demo", "-o", out, "--dataroot", world, "--workers", 0, "--tune-split", "train", "--eval-split", "val"
    )
    assert code == 0, err
    summary = json.loads((out / "demo_summary.json").read_text())
    assert summary["world"] == str(world) and not (tmp_path / "cache").exists()
    assert (out / "detections" / "lidar_val.parquet").is_file()
    code, _, err = run_cli(
        "demo", "-o", tmp_path / "same", "--dataroot", world, "--tune-split", "val", "--eval-split", "val"
    )
    assert code == 1 and "would not be held out" in err
    assert sorted(p.relative_to(world) for p in world.rglob("*")) == before

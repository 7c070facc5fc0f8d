"""The quick start's main job end to end, at a small size."""

import json


def test_demo_runs_end_to_end(tmp_path, run_cli):
    out = tmp_path / "demo"
    code, stdout, err = run_cli("demo", "-o", out, "--scenes", 3, "--samples-per-scene", 4, "--workers", 1)
    assert code == 0, err
    assert "LT3D mAP %" in stdout and "filter radius chosen on train" in stdout
    summary = json.loads((out / "demo_summary.json").read_text())
    assert len(summary) == 4 and all(set(v["groups"]) == {"Many", "Medium", "Few", "All"} for v in summary.values())
    for path in ("gt_val/gt.parquet", "detections/lidar_val.parquet", "sweep/sweep.csv", "sample.png",
                 "eval/lidar_filter_rescore/metrics_summary.json", "eval/lidar_filter_rescore/plots/ap_by_class.png"):
        assert (out / path).is_file(), path
    code, _, err = run_cli("demo", "-o", out)
    assert code == 1 and "not empty" in err

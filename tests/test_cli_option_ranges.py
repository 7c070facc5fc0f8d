"""Numeric options are range-checked, NaN included: one line, exit 1, nothing written."""

import pytest
from helpers import error_lines


@pytest.mark.parametrize(
    "option, value",
    [
        ("--image-scale", "nan"),
        ("--beams", "0"),
        ("--clutter", "-5"),
        ("--appearance-similarity", "2"),
        ("--sweeps", "0"),
        ("--sweeps", "-1"),
        ("--tail-boost", "nan"),
        ("--range-noise", "-0.1"),
    ],
)
def test_synth_refuses_out_of_range_values(tmp_path, run_cli, option, value):
    code, _, err = run_cli("synth", "-o", tmp_path / "w", "--scenes", 1, option, value)
    assert code == 1 and f"invalid {option}" in err and len(error_lines(err)) == 1
    assert not (tmp_path / "w").exists()


@pytest.mark.parametrize(
    "stage, kwargs",
    [
        ("filter", {"min_rgb_score": float("nan")}),
        ("filter", {"radius_m": float("nan")}),
        ("rescore", {"up_factor": float("nan")}),
        ("rescore", {"iou_threshold": float("nan")}),
        ("latefusion", {"unmatched_factor": float("nan")}),
    ],
)
def test_stages_refuse_nan_parameters(stage, kwargs):
    from lt3d.errors import LT3DError
    from lt3d.fusion import Filter, LateFusion, Rescore

    cls = {"filter": Filter, "rescore": Rescore, "latefusion": LateFusion}[stage]
    with pytest.raises(LT3DError):
        cls(**kwargs)


@pytest.mark.parametrize("radii", ["-1,2", "nan,1", "inf", ""])
def test_sweep_refuses_radii_that_are_not_distances_before_reading(small_tables, run_cli, tmp_path, radii):
    """Checked by sweep_files (said as --radii), before any table is read: the LiDAR path is missing."""
    missing = tmp_path / "no-lidar.parquet"
    out = tmp_path / "sweep"
    args = ("--rgb", small_tables / "rgb.parquet", "--gt", small_tables / "gt", "-o", out, f"--radii={radii}")
    code, _, err = run_cli("sweep", "--lidar", missing, *args)
    assert code == 1 and len(error_lines(err)) == 1, err
    assert "error: --radii needs one or more finite radii >= 0 m, got [" in err and not out.exists()


@pytest.mark.parametrize("value", ["-5", "0", "nan"])
def test_eval_refuses_class_ranges_that_are_not_distances(small_tables, run_cli, tmp_path, value):
    code, _, err = run_cli(
        "eval",
        "--gt",
        small_tables / "gt",
        "--pred",
        small_tables / "lidar.parquet",
        "--class-range",
        f"car={value}",
        "-o",
        tmp_path / "ev",
        "-q",
        "--no-plots",
    )
    assert code == 1 and "class ranges must be > 0 m" in err and len(error_lines(err)) == 1, err
    assert not (tmp_path / "ev").exists()


def test_an_infinite_class_range_is_no_limit(small_tables, run_cli, tmp_path):
    """Inf stays allowed: every car with points counts, however far (a count by hand), more than
    within the default 50 m.
    """
    import json

    from lt3d.tables import read_parquet

    num_gt = {}
    for name, extra in (("inf", ["--class-range", "car=inf"]), ("default", [])):
        code, _, err = run_cli(
            "eval",
            "--gt",
            small_tables / "gt",
            "--pred",
            small_tables / "lidar.parquet",
            *extra,
            "-o",
            tmp_path / name,
            "-q",
            "--no-plots",
        )
        assert code == 0, err
        num_gt[name] = json.loads((tmp_path / name / "metrics_summary.json").read_text())["lt3d"]["num_gt"]["car"]
    gt = read_parquet(small_tables / "gt" / "gt.parquet")
    n_cars = int(((gt.col("label") == "car") & (gt.col("num_lidar_pts") + gt.col("num_radar_pts") > 0)).sum())
    assert num_gt["inf"] == n_cars > num_gt["default"], (num_gt, n_cars)

"""The fusion commands end to end on a small simulated world, and their bad-input behaviour."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import write_simulated_tables

from lt3d.tables import read_parquet


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    return write_simulated_tables(tmp_path_factory.mktemp("world"), 40, 4, 200, 100)


def test_filter_rescore_run_agree(world_dir, run_cli, tmp_path):
    d = world_dir
    code, out, err = run_cli(
        "filter",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--radius",
        3,
        "-o",
        tmp_path / "f.parquet",
    )
    assert code == 0, err
    assert "filter: per-class summary" in out and "removed" in out
    code, out, err = run_cli(
        "rescore",
        "--lidar",
        tmp_path / "f.parquet",
        "--boxes2d",
        d / "b2d.parquet",
        "--cameras",
        d / "gt" / "cameras.parquet",
        "-o",
        tmp_path / "fr.parquet",
    )
    assert code == 0, err
    code, out, err = run_cli(
        "run",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--boxes2d",
        d / "b2d.parquet",
        "--cameras",
        d / "gt" / "cameras.parquet",
        "--stage",
        "filter:radius=3",
        "--stage",
        "rescore:iou=0.5",
        "-o",
        tmp_path / "run.parquet",
    )
    assert code == 0, err
    two_step, one_go = read_parquet(tmp_path / "fr.parquet"), read_parquet(tmp_path / "run.parquet")
    np.testing.assert_array_equal(two_step.col("score"), one_go.col("score"))
    assert [p["stage"] for p in one_go.provenance if "stage" in p][-2:] == ["filter", "rescore"]
    toml = tmp_path / "p.toml"
    toml.write_text('[[stage]]\ntype = "filter"\nradius_m = 3\n[[stage]]\ntype = "rescore"\niou_threshold = 0.5\n')
    code, out, err = run_cli(
        "run",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--boxes2d",
        d / "b2d.parquet",
        "--cameras",
        d / "gt" / "cameras.parquet",
        "--pipeline",
        toml,
        "-o",
        tmp_path / "toml.parquet",
    )
    assert code == 0, err
    np.testing.assert_array_equal(read_parquet(tmp_path / "toml.parquet").col("score"), one_go.col("score"))
    code, out, _ = run_cli("run", "--lidar", d / "lidar.parquet", "--pipeline", toml, "--dry-run")
    assert code == 0 and json.loads(out)[0]["parameters"]["radius_m"] == 3.0


def test_json_inputs_and_outputs(world_dir, run_cli, tmp_path):
    d = world_dir
    code, _, err = run_cli("convert", d / "rgb.parquet", "-o", tmp_path / "rgb.json")
    assert code == 0, err
    code, _, err = run_cli(
        "filter",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        tmp_path / "rgb.json",
        "--preset",
        "nuscenes-lt3d",
        "-o",
        tmp_path / "f.json",
        "-q",
    )
    assert code == 0, err
    assert "results" in json.loads((tmp_path / "f.json").read_text())


@pytest.mark.slow
def test_sweep_writes_tables_plot_and_best_radii(world_dir, run_cli, tmp_path):
    d = world_dir
    out_dir = tmp_path / "sweep"
    code, out, err = run_cli(
        "sweep",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--gt",
        d / "gt",
        "--radii",
        "1,4,16",
        "-o",
        out_dir,
        "--workers",
        2,
        "-q",
    )
    assert code == 0, err
    assert "best radius overall" in out
    summary = json.loads((out_dir / "sweep.json").read_text())
    assert summary["radii"] == [None, 1.0, 4.0, 16.0]
    kept = summary["kept"]
    assert kept[1] <= kept[2] <= kept[3] <= kept[0]  # monotone in the radius
    assert (out_dir / "sweep_map.png").stat().st_size > 1000
    lines = (out_dir / "sweep.csv").read_text().splitlines()
    assert lines[0].startswith("radius_m,kept,mAP_Many") and len(lines) == 5
    # The sweep's baseline equals a direct evaluation of the unfiltered table.
    code, _, err = run_cli(
        "eval", "--gt", d / "gt", "--pred", d / "lidar.parquet", "-o", tmp_path / "ev", "--no-plots", "-q"
    )
    assert code == 0, err
    direct = json.loads((tmp_path / "ev" / "metrics_summary.json").read_text())
    assert summary["groups"][0]["All"] == pytest.approx(direct["lt3d"]["groups"]["All"]["0"])
    # Each radius equals filtering with the filter command and evaluating that table (the sweep
    # prepares the GT once and masks the prepared predictions instead).
    for i, radius in enumerate(summary["radii"][1:], start=1):
        code, _, err = run_cli(
            "filter",
            "--lidar",
            d / "lidar.parquet",
            "--rgb",
            d / "rgb.parquet",
            "--radius",
            radius,
            "-o",
            tmp_path / f"f{i}.parquet",
            "-q",
        )
        assert code == 0, err
        code, _, err = run_cli(
            "eval", "--gt", d / "gt", "--pred", tmp_path / f"f{i}.parquet", "-o", tmp_path / f"e{i}", "--no-plots", "-q"
        )
        assert code == 0, err
        direct = json.loads((tmp_path / f"e{i}" / "metrics_summary.json").read_text())
        for group, value in summary["groups"][i].items():
            assert value == pytest.approx(direct["lt3d"]["groups"][group]["0"], abs=1e-12), (radius, group)
        for cls, value in summary["class_ap"][i].items():
            assert value == pytest.approx(direct["mean_dist_aps"][cls], abs=1e-12), (radius, cls)
        assert summary["kept"][i] == pq.read_metadata(tmp_path / f"f{i}.parquet").num_rows
    code, _, err = run_cli(
        "filter",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--radius-per-class",
        out_dir / "best_radii.json",
        "-o",
        tmp_path / "best.parquet",
        "-q",
    )
    assert code == 0, err


def test_bad_inputs(world_dir, run_cli, tmp_path):
    d = world_dir
    lidar = d / "lidar.parquet"
    before = lidar.read_bytes()
    code, _, err = run_cli("filter", "--lidar", lidar, "--rgb", d / "rgb.parquet", "-o", lidar)
    assert code == 1 and "refusing to overwrite an input" in err and lidar.read_bytes() == before
    code, _, err = run_cli(
        "run",
        "--lidar",
        lidar,
        "--rgb",
        d / "rgb.parquet",
        "--stage",
        "filter",
        "--stage",
        "rescore",
        "-o",
        tmp_path / "x.parquet",
    )
    assert code == 1 and "needs --cameras" in err and not (tmp_path / "x.parquet").exists()
    code, _, err = run_cli("run", "--lidar", lidar, "--stage", "filter:radius=abc", "-o", tmp_path / "x.parquet")
    assert code == 1 and "radius_m must be a number" in err
    code, _, err = run_cli("run", "--lidar", lidar, "--stage", "blur", "-o", tmp_path / "x.parquet")
    assert code == 1 and "unknown stage 'blur'" in err
    bad = tmp_path / "bad.parquet"
    table = pq.read_table(d / "rgb.parquet")
    x = table.column("x").to_numpy().copy()
    x[3] = np.nan
    pq.write_table(table.set_column(table.column_names.index("x"), "x", [x]), bad)
    code, _, err = run_cli("filter", "--lidar", lidar, "--rgb", bad, "-o", tmp_path / "x.parquet")
    assert code == 1 and "'x' has NaN/inf in 1 row(s): 3" in err and "Traceback" not in err
    assert not (tmp_path / "x.parquet").exists()
    code, _, err = run_cli(
        "filter", "--lidar", lidar, "--rgb", d / "rgb.parquet", "--preset", "kitti", "-o", tmp_path / "x.parquet"
    )
    assert code == 1 and "unknown filter preset" in err


def test_the_cards_own_command_writes_a_default_output_beside_its_input(world_dir, run_cli, tmp_path):
    """`lt3d-fuse filter --lidar cp.parquet --rgb fcos.parquet --radius 2`, exactly as the card
    writes it: no -o, the output is named after the stage and its parameters.
    """
    import shutil

    shutil.copy(world_dir / "lidar.parquet", tmp_path / "cp.parquet")
    shutil.copy(world_dir / "rgb.parquet", tmp_path / "fcos.parquet")
    code, out, err = run_cli(
        "filter", "--lidar", tmp_path / "cp.parquet", "--rgb", tmp_path / "fcos.parquet", "--radius", "2", "-q"
    )
    assert code == 0, err
    target = tmp_path / "cp.filter-r2.parquet"
    assert f"wrote {target}" in out and pq.read_metadata(target).num_rows > 0
    cams = world_dir / "gt" / "cameras.parquet"
    code, out, err = run_cli(
        "rescore", "--lidar", target, "--cameras", cams, "--boxes2d", world_dir / "b2d.parquet", "-q"
    )
    assert code == 0, err
    assert (tmp_path / "cp.filter-r2.rescore-iou0.5.parquet").is_file()
    code, out, err = run_cli(
        "run",
        "--lidar",
        tmp_path / "cp.parquet",
        "--rgb",
        tmp_path / "fcos.parquet",
        "--stage",
        "filter:radius=4",
        "-q",
    )
    assert code == 0, err
    assert (tmp_path / "cp.filter-r4.parquet").is_file()


@pytest.mark.parametrize(
    "args",
    [
        ("filter", "--classes", "spaceship"),
        ("filter", "--radius-per-class", "spaceship=2"),
        ("run", "--stage", "filter:classes=child|spaceship"),
        ("sweep", "--classes", "spaceship"),
    ],
)
def test_unknown_class_names_are_errors_in_every_command(world_dir, run_cli, tmp_path, args):
    d = world_dir
    command, *rest = args
    extra = ("--gt", d / "gt", "--radii", "1,2") if command == "sweep" else ()
    code, _, err = run_cli(
        command,
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        *rest,
        *extra,
        "-o",
        tmp_path / "out.parquet" if command != "sweep" else tmp_path / "sweep",
    )
    assert code == 1 and "not in taxonomy 'nuscenes-lt3d': spaceship" in err, err
    assert list(tmp_path.iterdir()) == []


TAXONOMY_COMMANDS = {
    "filter": lambda d, o: ["filter", "--lidar", d / "lidar.parquet", "--rgb", d / "rgb.parquet", "-o", o, "-q"],
    "rescore": lambda d, o: [
        "rescore",
        "--lidar",
        d / "lidar.parquet",
        "--boxes2d",
        d / "b2d.parquet",
        "--cameras",
        d / "gt" / "cameras.parquet",
        "-o",
        o,
        "-q",
    ],
    "run": lambda d, o: [
        "run",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--stage",
        "filter:radius=2",
        "-o",
        o,
        "-q",
    ],
    "latefuse": lambda d, o: [
        "latefuse",
        "--lidar",
        d / "lidar.parquet",
        "--boxes2d",
        d / "b2d.parquet",
        "--cameras",
        d / "gt" / "cameras.parquet",
        "--preset",
        "lt3d-lf",
        "-o",
        o,
        "-q",
    ],
    "sweep": lambda d, o: [
        "sweep",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--gt",
        d / "gt",
        "--radii",
        "2",
        "-o",
        o.with_suffix(""),
        "--workers",
        "0",
        "-q",
    ],
    "info": lambda d, o: ["info", d / "lidar.parquet"],
    "validate": lambda d, o: ["validate", d / "lidar.parquet"],
    "convert": lambda d, o: ["convert", d / "lidar.parquet", "-o", o],
}


@pytest.mark.parametrize("command", list(TAXONOMY_COMMANDS))
def test_every_command_reading_labels_honours_taxonomy(small_tables, run_cli, tmp_path, command):
    """--taxonomy is accepted everywhere labels are read, and a table declaring another taxonomy is
    refused rather than read as if it were in the given one.
    """
    out = tmp_path / "out.parquet"
    args = TAXONOMY_COMMANDS[command](small_tables, out)
    code, _, err = run_cli(*args, "--taxonomy", "av2")
    assert code == 1 and "its labels are in taxonomy 'nuscenes-lt3d', not 'av2'" in err, err
    assert not out.exists() and not out.with_suffix("").exists()
    code, _, err = run_cli(*args, "--taxonomy", "nuscenes-lt3d")
    assert code == 0, err


def test_taxonomy_decides_a_plain_tables_labels(small_tables, run_cli, tmp_path):
    """Labels that fit both built-ins ('car', 'truck') read as nuscenes-lt3d by default and as the
    10-class nuscenes taxonomy when told.
    """
    data = pq.read_table(small_tables / "lidar.parquet").replace_schema_metadata(None)
    labels = np.asarray(data.column("label").to_pylist())
    data = data.filter(np.isin(labels, ["car", "truck"]))
    pq.write_table(data, tmp_path / "plain.parquet")
    for given, expected in ((None, "nuscenes-lt3d"), ("nuscenes", "nuscenes")):
        code, out, err = run_cli(
            "info", tmp_path / "plain.parquet", "--json", *(["--taxonomy", given] if given else [])
        )
        assert code == 0, err
        assert json.loads(out)["taxonomy"] == expected


def test_av2_feather_in_and_out_of_the_stage_commands(av2_root, run_cli, tmp_path):
    """AV2 users keep their format: a filter on av2 detections .feather writes .feather (by default
    beside the input, named after the stage), with the same boxes a Parquet run keeps.
    """
    import shutil

    src = tmp_path / "dets.feather"
    shutil.copy(av2_root / "eval_toy" / "detections.feather", src)
    code, out, err = run_cli("filter", "--lidar", src, "--rgb", src, "--radius", 2, "--preset", "av2-lt3d", "-q")
    outputs = list(tmp_path.glob("dets.filter-r2-*.feather"))  # the preset's classes: a digest in the name
    assert code == 0 and len(outputs) == 1, err
    code, _, err = run_cli(
        "filter",
        "--lidar",
        src,
        "--rgb",
        src,
        "--radius",
        2,
        "--preset",
        "av2-lt3d",
        "-o",
        tmp_path / "f.parquet",
        "-q",
    )
    assert code == 0, err
    from lt3d.convert.formats import read_boxes3d

    feather_out, parquet_out = read_boxes3d(outputs[0]), read_parquet(tmp_path / "f.parquet")
    assert len(feather_out) == len(parquet_out) > 0
    np.testing.assert_allclose(np.sort(feather_out.col("score")), np.sort(parquet_out.col("score")), rtol=1e-6)
    code, _, err = run_cli("filter", "--lidar", src, "--rgb", src, "--radius", 2, "-o", tmp_path / "f.txt", "-q")
    assert code == 1 and "is written as .parquet, .json (nuScenes results), .feather or .csv" in err


@pytest.mark.slow  # the default tier stays under 3 minutes; CI's long tier runs it
def test_outputs_are_never_replaced_silently_and_name_their_inputs(world_dir, run_cli, tmp_path):
    """#28: `filter --radius 4` after `filter --preset nuscenes-lt3d --radius 4` used to overwrite
    the first output (both defaulted to cp.filter-r4.parquet); an existing output is now refused
    without --overwrite, the default names differ, and provenance names each input with its SHA-256.
    """
    import hashlib
    import os
    import shutil

    lidar, rgb = tmp_path / "cp.parquet", tmp_path / "fcos.parquet"
    shutil.copy(world_dir / "lidar.parquet", lidar)
    shutil.copy(world_dir / "rgb.parquet", rgb)
    code, out, err = run_cli("filter", "--lidar", lidar, "--rgb", rgb, "--preset", "nuscenes-lt3d", "--radius", 4)
    assert code == 0, err
    assert (
        "for 14 classes (truck, trailer" in out
        and "4 pass through unfiltered (car, adult, traffic_cone, barrier)" in out
    )
    first = sorted(tmp_path.glob("cp.filter-r4*.parquet"))
    assert len(first) == 1 and first[0].name != "cp.filter-r4.parquet"  # the preset's classes are in the name
    code, out, err = run_cli("filter", "--lidar", lidar, "--rgb", rgb, "--radius", 4)
    assert code == 0, err
    assert "for every class" in out
    assert (tmp_path / "cp.filter-r4.parquet").is_file() and first[0].is_file()
    before = (tmp_path / "cp.filter-r4.parquet").read_bytes()
    code, _, err = run_cli("filter", "--lidar", lidar, "--rgb", rgb, "--radius", 4, "--min-rgb-score", 0.0)
    assert code == 1 and "cp.filter-r4.parquet already exists; pass --overwrite" in err
    assert (tmp_path / "cp.filter-r4.parquet").read_bytes() == before
    code, _, err = run_cli("filter", "--lidar", lidar, "--rgb", rgb, "--radius", 4, "--overwrite")
    assert code == 0, err
    entry = read_parquet(tmp_path / "cp.filter-r4.parquet").provenance[-1]
    assert entry["tool"] == "lt3d-fuse filter"
    for role, path in (("lidar", lidar), ("rgb", rgb)):
        assert entry["inputs"][role] == {
            "path": str(path.resolve()),
            "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        }
    # Written files get the mode the umask gives (the temporary file's 0600 does not survive).
    old = os.umask(0o022)
    try:
        code, _, err = run_cli("filter", "--lidar", lidar, "--rgb", rgb, "--radius", 1, "-o", tmp_path / "m.parquet")
        assert code == 0, err
        assert (tmp_path / "m.parquet").stat().st_mode & 0o777 == 0o644
        code, _, err = run_cli(
            "sweep",
            "--lidar",
            lidar,
            "--rgb",
            rgb,
            "--gt",
            world_dir / "gt",
            "--radii",
            "1,2",
            "-o",
            tmp_path / "sweep",
            "-q",
            "--workers",
            1,
        )
        assert code == 0, err
        assert (tmp_path / "sweep").stat().st_mode & 0o777 == 0o755
        assert (tmp_path / "sweep" / "sweep.csv").stat().st_mode & 0o777 == 0o644
        os.umask(0o077)
        code, _, err = run_cli("filter", "--lidar", lidar, "--rgb", rgb, "--radius", 1, "-o", tmp_path / "p.parquet")
        assert code == 0, err
        assert (tmp_path / "p.parquet").stat().st_mode & 0o777 == 0o600
    finally:
        os.umask(old)

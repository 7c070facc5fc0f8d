"""Every option that names a side file (pipeline TOML, radius JSON, eval config, taxonomy, infos,
late-fusion calibration, scene list) answers a binary, malformed or wrongly shaped file with one
line naming the file: exit 1, no traceback, nothing written.
"""

import os

import pytest
from helpers import error_lines

CONTENTS = {"binary": bytes(range(256)) * 4, "malformed": b'{"a": ', "list": b"[1, 2]", "strings": b'{"car": "far"}'}

OPTIONS = {
    "pipeline": lambda d, f, o: ["run", "--lidar", d / "lidar.parquet", "--pipeline", f, "-o", o / "x.parquet"],
    "radius-per-class": lambda d, f, o: [
        "filter",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--radius-per-class",
        f,
        "-o",
        o / "x.parquet",
        "-q",
    ],
    "config": lambda d, f, o: [
        "eval",
        "--gt",
        d / "gt",
        "--pred",
        d / "lidar.parquet",
        "--config",
        f,
        "-o",
        o / "ev",
        "-q",
        "--no-plots",
    ],
    "taxonomy": lambda d, f, o: [
        "eval",
        "--gt",
        d / "gt",
        "--pred",
        d / "lidar.parquet",
        "--taxonomy",
        f,
        "-o",
        o / "ev",
        "-q",
        "--no-plots",
    ],
    "infos": lambda d, f, o: ["gt", "--infos", f, "-o", o / "g"],
    "calibration": lambda d, f, o: [
        "latefuse",
        "--lidar",
        d / "lidar.parquet",
        "--boxes2d",
        d / "b2d.parquet",
        "--cameras",
        d / "gt" / "cameras.parquet",
        "--calibration",
        f,
        "-o",
        o / "x.parquet",
        "-q",
    ],
}


@pytest.mark.parametrize("content", list(CONTENTS))
@pytest.mark.parametrize("option", list(OPTIONS))
def test_a_bad_side_file_is_one_line_naming_it(small_tables, run_cli, tmp_path, option, content):
    side = tmp_path / "side.json"
    side.write_bytes(CONTENTS[content])
    out = tmp_path / "out"
    out.mkdir()
    code, _, err = run_cli(*OPTIONS[option](small_tables, side, out))
    lines = error_lines(err)
    assert code == 1 and "Traceback" not in err, err
    assert lines and lines[0].startswith("error: ") and str(side) in lines[0], err
    assert os.listdir(out) == []


@pytest.mark.parametrize("content", ["binary", "malformed", "strings"])
def test_a_bad_scene_list_is_one_line_naming_it(synth_tables_root, run_cli, tmp_path, content):
    side = tmp_path / "scenes.json"
    side.write_bytes({"strings": b"[1, 2]"}.get(content, CONTENTS[content]))
    code, _, err = run_cli("gt", "--dataroot", synth_tables_root, "--split", side, "-o", tmp_path / "g")
    assert code == 1 and error_lines(err)[0].startswith(f"error: {side}: ") and "Traceback" not in err, err
    assert not (tmp_path / "g").exists()


@pytest.fixture(scope="module")
def synth_tables_root(tmp_path_factory):
    from lt3d.data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("synth_tables")
    generate(root, SynthConfig(scenes=2, samples_per_scene=2, tables_only=True, seed=3))
    return root

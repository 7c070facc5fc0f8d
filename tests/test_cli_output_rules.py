"""The output rules, command by command: a command that writes a file refuses an
existing one unless --overwrite, never writes over one of its inputs and refuses a folder given as
a file; a report command refuses a non-empty folder unless --overwrite, and then replaces only
its own files. Each case is one error line, exit 1, nothing written or lost.
"""

from pathlib import Path

import pytest
from helpers import error_lines


def _file_commands(t: Path) -> dict[str, list]:
    """Command -> its arguments before ``-o OUT`` (the small_tables fixture's files)."""
    cams = t / "gt" / "cameras.parquet"
    return {
        "convert": ["convert", t / "lidar.parquet"],
        "filter": ["filter", "--lidar", t / "lidar.parquet", "--rgb", t / "rgb.parquet", "--radius", "2"],
        "rescore": ["rescore", "--lidar", t / "lidar.parquet", "--boxes2d", t / "b2d.parquet", "--cameras", cams],
        "latefuse": [
            "latefuse",
            "--lidar",
            t / "lidar.parquet",
            "--boxes2d",
            t / "b2d.parquet",
            "--cameras",
            cams,
            "--preset",
            "lt3d-lf",
        ],
        "run": ["run", "--lidar", t / "lidar.parquet", "--rgb", t / "rgb.parquet", "--stage", "filter:radius=2"],
        "calibrate": [
            "calibrate",
            "--lidar",
            t / "lidar.parquet",
            "--boxes2d",
            t / "b2d.parquet",
            "--cameras",
            cams,
            "--gt",
            t / "gt",
            "--step",
            "0.5",
        ],
    }


SUFFIX = {"convert": ".json", "calibrate": ".json"}
COMMANDS = ("convert", "filter", "rescore", "latefuse", "run", "calibrate")


@pytest.mark.parametrize("command", COMMANDS)
def test_an_existing_output_is_kept_unless_overwrite(command, small_tables, tmp_path, run_cli):
    args = _file_commands(small_tables)[command]
    out = tmp_path / f"out{SUFFIX.get(command, '.parquet')}"
    out.write_text("a user's file")
    code, _, err = run_cli(*args, "-o", out)
    assert code == 1 and len(error_lines(err)) == 1 and "--overwrite" in err, err
    assert out.read_text() == "a user's file"
    code, _, err = run_cli(*args, "-o", out, "--overwrite", *(["-q"] if command != "convert" else []))
    assert code == 0, err
    assert out.read_bytes() != b"a user's file"


@pytest.mark.parametrize("command", COMMANDS)
def test_an_input_or_a_folder_as_the_output_is_refused(command, small_tables, tmp_path, run_cli):
    args = _file_commands(small_tables)[command]
    lidar = small_tables / "lidar.parquet"
    before = lidar.read_bytes()
    code, _, err = run_cli(*args, "-o", lidar, "--overwrite")
    assert code == 1 and len(error_lines(err)) == 1 and "input" in err, err
    assert lidar.read_bytes() == before
    folder = tmp_path / f"folder{SUFFIX.get(command, '.parquet')}"
    folder.mkdir()
    (folder / "mine.txt").write_text("keep")
    code, _, err = run_cli(*args, "-o", folder, "--overwrite")
    assert code == 1 and "existing folder" in err, err
    assert [p.name for p in folder.iterdir()] == ["mine.txt"]


def test_calibrate_never_writes_over_its_start_calibration(small_tables, tmp_path, run_cli):
    args = _file_commands(small_tables)["calibrate"]
    start = tmp_path / "start.json"
    code, _, err = run_cli(*args, "-o", start, "-q")
    assert code == 0, err
    before = start.read_bytes()
    code, _, err = run_cli(*args, "--start", start, "-o", start, "--overwrite")
    assert code == 1 and "input" in err and start.read_bytes() == before


def _report_commands(t: Path, gt2d_dir: Path) -> dict[str, list]:
    return {
        "eval": ["eval", "--gt", t / "gt", "--pred", t / "lidar.parquet", "--protocol", "nuscenes-lt3d"],
        "eval2d": ["eval2d", "--gt", gt2d_dir, "--pred", t / "b2d.parquet"],
        "sweep": [
            "sweep",
            "--lidar",
            t / "lidar.parquet",
            "--rgb",
            t / "rgb.parquet",
            "--gt",
            t / "gt",
            "--radii",
            "2",
            "--workers",
            "1",
        ],
        "compare": [
            "compare",
            "--gt",
            t / "gt",
            "--pred",
            t / "lidar.parquet",
            "--pred",
            t / "rgb.parquet",
            "--bootstrap",
            "5",
        ],
    }


@pytest.fixture(scope="module")
def gt2d_dir(small_tables, tmp_path_factory):
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.tables.gt_dir import GTDir, read_gt_dir, write_gt_dir

    gt = read_gt_dir(small_tables / "gt")
    out = tmp_path_factory.mktemp("gt2d")
    write_gt_dir(out, GTDir(gt=None, frames=None, cameras=gt.cameras, gt2d=project_gt_2d(gt.gt, gt.cameras)))
    return out


@pytest.mark.parametrize("command", ("eval", "eval2d", "sweep", "compare"))
def test_a_report_folder_keeps_the_users_files(command, small_tables, gt2d_dir, tmp_path, run_cli):
    args = _report_commands(small_tables, gt2d_dir)[command]
    out = tmp_path / "report"
    code, _, err = run_cli(*args, "-o", out)
    assert code == 0, err
    made = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    (out / "notes.txt").write_text("mine")
    sub = next((p for p in out.iterdir() if p.is_dir()), None)
    if sub is not None:  # a user's file inside the report's own subfolder (plots/) too
        (sub / "my_figure.png").write_text("mine")
    code, _, err = run_cli(*args, "-o", out)
    assert code == 1 and len(error_lines(err)) == 1 and "not empty" in err and "--overwrite" in err, err
    code, _, err = run_cli(*args, "-o", out, "--overwrite")
    assert code == 0, err
    assert (out / "notes.txt").read_text() == "mine"
    if sub is not None:
        assert (sub / "my_figure.png").read_text() == "mine"
    after = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert set(made) <= set(after)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    code, _, err = run_cli(*args, "-o", a_file)
    assert code == 1 and "not a folder" in err and a_file.read_text() == "x"


@pytest.mark.parametrize(
    "column, value", [("score", float("inf")), ("score", float("-inf")), ("my_extra", float("inf"))]
)
def test_infinite_scores_and_values_are_refused_by_every_reader(column, value, small_tables, tmp_path, run_cli):
    """An infinite score (or any infinite float, extras included) used to pass the readers, and
    late fusion carried it into its output: refused in one place, the table checks, for every
    command that reads the table.
    """
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = pq.read_table(small_tables / "lidar.parquet")
    values = np.asarray(data.column("score").to_numpy() if column == "score" else np.zeros(data.num_rows), np.float64)
    values[3] = value
    if column == "score":
        data = data.set_column(data.column_names.index("score"), "score", pa.array(values.astype(np.float32)))
    else:
        data = data.append_column(column, pa.array(values))
    bad = tmp_path / "bad.parquet"
    pq.write_table(data, bad)
    for args in (
        ["convert", bad, "-o", tmp_path / "x.json"],
        [
            "filter",
            "--lidar",
            bad,
            "--rgb",
            small_tables / "rgb.parquet",
            "--radius",
            "2",
            "-o",
            tmp_path / "f.parquet",
        ],
        [
            "latefuse",
            "--lidar",
            bad,
            "--boxes2d",
            small_tables / "b2d.parquet",
            "--cameras",
            small_tables / "gt" / "cameras.parquet",
            "--preset",
            "lt3d-lf",
            "-o",
            tmp_path / "l.parquet",
        ],
        ["eval", "--gt", small_tables / "gt", "--pred", bad, "-o", tmp_path / "r"],
    ):
        code, _, err = run_cli(*args)
        assert code == 1 and f"'{column}' is infinite" in err, (args[0], err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.parquet"]


def test_calibrate_refuses_to_fit_on_nothing(small_tables, tmp_path, run_cli):
    """An empty LiDAR table or a GT_DIR without boxes used to write the start preset as a fitted
    calibration (exit 0): now one line saying what is empty, nothing written.
    """
    import pyarrow.parquet as pq

    from lt3d.tables.gt_dir import GTDir, read_gt_dir, write_gt_dir

    data = pq.read_table(small_tables / "lidar.parquet")
    empty = tmp_path / "empty.parquet"
    pq.write_table(data.slice(0, 0).replace_schema_metadata(data.schema.metadata), empty)
    args = ["--boxes2d", small_tables / "b2d.parquet", "--cameras", small_tables / "gt" / "cameras.parquet"]
    code, _, err = run_cli("calibrate", "--lidar", empty, *args, "--gt", small_tables / "gt", "-o", tmp_path / "c.json")
    assert code == 1 and "no rows" in err and not (tmp_path / "c.json").exists(), err
    gt = read_gt_dir(small_tables / "gt")
    write_gt_dir(tmp_path / "nogt", GTDir(gt.gt.filter(gt.gt.col("x") > 1e9), gt.frames, gt.cameras, gt.bike_racks))
    for method in ("coordinate", "platt"):
        code, _, err = run_cli(
            "calibrate",
            "--lidar",
            small_tables / "lidar.parquet",
            *args,
            "--gt",
            tmp_path / "nogt",
            "-o",
            tmp_path / "c.json",
            "--method",
            method,
        )
        assert code == 1 and "no boxes" in err and not (tmp_path / "c.json").exists(), (method, err)


@pytest.mark.parametrize(
    "command, flag",
    [
        ("synth", "--seed"),
        ("demo", "--seed"),
        ("train", "--seed"),
        ("reproduce", "--seed"),
        ("reproduce", "--seeds"),
        ("eval", "--seed"),
        ("compare", "--seed"),
    ],
)
@pytest.mark.parametrize("value", ["99999999999999999999", "-1"])
def test_every_seed_is_range_checked_before_any_work(command, flag, value, small_tables, tmp_path, run_cli):
    out = tmp_path / "out"
    args = {
        "synth": ["synth", "-o", out, "--tables-only"],
        "demo": ["demo", "-o", out, "--simulated"],
        "train": ["train", "centerpoint", "--dataroot", tmp_path, "-o", out],
        "reproduce": ["reproduce", "-o", out, "--scenes", "3"],
        "eval": [
            "eval",
            "--gt",
            small_tables / "gt",
            "--pred",
            small_tables / "lidar.parquet",
            "-o",
            out,
            "--bootstrap",
            "5",
        ],
        "compare": [
            "compare",
            "--gt",
            small_tables / "gt",
            "--pred",
            small_tables / "lidar.parquet",
            "--pred",
            small_tables / "lidar.parquet",
            "-o",
            out,
        ],
    }[command]
    if flag == "--seeds":
        value = f"0,{value}" if not value.startswith("-") else value
    code, _, err = run_cli(*args, flag, value)
    assert code != 0 and len(error_lines(err)) == 1, err
    assert "seed" in err and "Traceback" not in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    "config, key",
    [
        ({"min_recall": "abc"}, "min_recall"),
        ({"dist_ths_m": 2}, "dist_ths_m"),
        ({"lca_levels": ["0"]}, "lca_levels"),
        ({"confusion": "yes"}, "confusion"),
    ],
)
def test_hand_written_eval_configs_are_type_checked(config, key, small_tables, tmp_path, run_cli):
    import json

    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(config))
    code, _, err = run_cli(
        "eval",
        "--gt",
        small_tables / "gt",
        "--pred",
        small_tables / "lidar.parquet",
        "-o",
        tmp_path / "r",
        "--config",
        path,
    )
    assert code == 1 and len(error_lines(err)) == 1 and f"'{key}' must be" in err and "Traceback" not in err, err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "toml, needle",
    [
        ('type = ["filter"]', "'type' must be a string"),
        ('type = "filter"\nclasses = 5', "classes must be a list"),
        ('type = "filter"\nclass_agnostic = 3', "must be true or false"),
        ('type = "filter"\nradius = "far"', "must be a number"),
    ],
)
def test_pipeline_toml_values_are_type_checked(toml, needle, small_tables, tmp_path, run_cli):
    path = tmp_path / "p.toml"
    path.write_text(f"[[stage]]\n{toml}\n")
    code, _, err = run_cli(
        "run",
        "--lidar",
        small_tables / "lidar.parquet",
        "--rgb",
        small_tables / "rgb.parquet",
        "--pipeline",
        path,
        "-o",
        tmp_path / "o.parquet",
    )
    assert code == 1 and len(error_lines(err)) == 1 and needle in err and "stage 1" in err, err
    assert not (tmp_path / "o.parquet").exists()


def _without_samples(src: Path, dst: Path, drop_first_sample: bool = False, repeat: int = 1) -> Path:
    """The table with its declared-sample list removed (and, optionally, its first sample's rows
    dropped or every row repeated), as another toolkit would write it.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = pq.read_table(src)
    meta = {k: v for k, v in (data.schema.metadata or {}).items() if k != b"lt3d.samples"}
    if drop_first_sample:
        tokens = data.column("sample_token").to_pylist()
        data = data.filter(pa.array([t != tokens[0] for t in tokens]))
    if repeat > 1:
        data = pa.concat_tables([data] * repeat)
    pq.write_table(data.replace_schema_metadata(meta), dst)
    return dst


def test_every_refusal_names_only_options_its_command_has(small_tables, tmp_path, run_cli):
    """Each command's refusals, walked: every --flag an error line names is an option of the
    command that printed it (calibrate and sweep used to advise --allow-missing-samples and
    --max-boxes-policy, which they lack; the library now names parameters and the CLI maps them).
    """
    import re

    from lt3d.cli.app import load_command

    def options_of(command: str) -> set[str]:
        return {opt for param in load_command(command).params for opt in (*param.opts, *param.secondary_opts)}

    t = small_tables
    partial = _without_samples(t / "lidar.parquet", tmp_path / "partial.parquet", drop_first_sample=True)
    crowded = _without_samples(t / "lidar.parquet", tmp_path / "crowded.parquet", repeat=60)
    cams = t / "gt" / "cameras.parquet"
    cases = [
        ["eval", "--gt", t / "gt", "--pred", partial, "-o", tmp_path / "e1"],
        ["eval", "--gt", t / "gt", "--pred", crowded, "-o", tmp_path / "e2"],
        [
            "calibrate",
            "--lidar",
            partial,
            "--boxes2d",
            t / "b2d.parquet",
            "--cameras",
            cams,
            "--gt",
            t / "gt",
            "-o",
            tmp_path / "c.json",
        ],
        [
            "sweep",
            "--lidar",
            crowded,
            "--rgb",
            t / "rgb.parquet",
            "--gt",
            t / "gt",
            "-o",
            tmp_path / "s",
            "--radii",
            "2",
            "--workers",
            "1",
        ],
        [
            "sweep",
            "--lidar",
            partial,
            "--rgb",
            t / "rgb.parquet",
            "--gt",
            t / "gt",
            "-o",
            tmp_path / "s2",
            "--radii",
            "2",
            "--workers",
            "1",
        ],
        ["compare", "--gt", t / "gt", "--pred", partial, "--pred", t / "lidar.parquet", "-o", tmp_path / "k"],
        ["demo", "-o", tmp_path / "d", "--eval-split", "train"],
        ["convert", t / "lidar.parquet", "-o", tmp_path / "x.unknown"],
    ]
    advised = 0
    for args in cases:
        code, _, err = run_cli(*args)
        assert code == 1, (args[0], err)
        lines = error_lines(err)
        assert lines, (args[0], err)
        options = options_of(str(args[0]))
        named = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", " ".join(lines)))
        assert named <= options, (args[0], named - options, err)
        advised += bool(named)
        # Parameter advice is translated, or left out where the command has no option for it.
        assert "=True" not in err and "max_boxes_policy" not in err and "`" not in err, err
    assert advised >= 3  # the commands that have the options still get the advice


def test_messages_that_used_to_send_the_user_the_wrong_way(small_tables, tmp_path, run_cli):
    t = small_tables
    # --radius-per-class with a missing JSON file: "no such file", not a class=value parse error
    code, _, err = run_cli(
        "filter",
        "--lidar",
        t / "lidar.parquet",
        "--rgb",
        t / "rgb.parquet",
        "--radius-per-class",
        tmp_path / "missing.json",
        "-o",
        tmp_path / "f.parquet",
    )
    assert code == 1 and "missing.json: no such file" in err, err
    # --cameras GT_DIR: its cameras.parquet is used
    code, _, err = run_cli(
        "rescore",
        "--lidar",
        t / "lidar.parquet",
        "--boxes2d",
        t / "b2d.parquet",
        "--cameras",
        t / "gt",
        "-o",
        tmp_path / "r.parquet",
        "-q",
    )
    assert code == 0 and (tmp_path / "r.parquet").is_file(), err
    # info on a GT_DIR: says it is a folder of tables and lists them
    code, _, err = run_cli("info", t / "gt")
    assert code == 1 and "a GT folder" in err and "gt.parquet" in err and len(error_lines(err)) == 1, err
    # a table in another taxonomy than the one it is combined with: no "as asked" when nothing was asked
    import pyarrow.parquet as pq

    data = pq.read_table(t / "rgb.parquet")
    meta = dict(data.schema.metadata)
    meta[b"lt3d.taxonomy"] = b"nuscenes"
    pq.write_table(data.replace_schema_metadata(meta), tmp_path / "rgb_other.parquet")
    code, _, err = run_cli(
        "filter",
        "--lidar",
        t / "lidar.parquet",
        "--rgb",
        tmp_path / "rgb_other.parquet",
        "--radius",
        "2",
        "-o",
        tmp_path / "f2.parquet",
    )
    assert code == 1 and "as asked" not in err and "expected here" in err, err


def test_a_code_running_pickle_is_refused_as_not_ours(tmp_path, run_cli, small_tables):
    """torch.load(weights_only=True) refuses it with advice to pass weights_only=False: the
    user sees neither torch's warning nor that advice, only what the file is.
    """
    import pickle

    class Evil:
        def __reduce__(self):
            return (print, ("this should never run",))

    path = tmp_path / "evil.pt"
    path.write_bytes(pickle.dumps(Evil()))
    code, out, err = run_cli(
        "detect", "centerpoint", "--checkpoint", path, "--dataroot", tmp_path, "-o", tmp_path / "d.parquet"
    )
    assert code == 1 and "not a checkpoint this toolkit wrote" in err and "weights_only" not in err, err
    assert "this should never run" not in out + err


def test_render_refuses_a_folder_and_an_existing_png_and_says_what_it_wrote(av2_root, tmp_path, run_cli):
    """`render -o FOLDER` used to print "wrote FOLDER" and write FOLDER.png beside it."""
    from lt3d.data.av2 import AV2Dataset

    ds = AV2Dataset(av2_root / "sensor", "val")
    log = next(lg for lg in ds.logs if ds.lidar_timestamps(lg))
    token = f"{log}:{ds.lidar_timestamps(log)[0]}"
    base = ["render", "--av2-root", av2_root / "sensor", "--sample", token]
    folder = tmp_path / "figs"
    folder.mkdir()
    code, _, err = run_cli(*base, "-o", folder)
    assert code == 1 and len(error_lines(err)) == 1 and ".png" in err, err
    assert list(tmp_path.iterdir()) == [folder] and not list(folder.iterdir())
    png = tmp_path / "bev.png"
    code, out, err = run_cli(*base, "-o", png)
    assert code == 0 and f"wrote {png}" in out, err
    code, _, err = run_cli(*base, "-o", png)
    assert code == 1 and "--overwrite" in err
    code, _, err = run_cli(*base, "-o", png, "--overwrite")
    assert code == 0, err

"""Converters: lossless nuScenes JSON round trip, AV2 feather/CSV, 2D text/CSV; CLI error handling."""

import json

import numpy as np
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
from helpers import error_lines

from lt3d.convert.av2 import read_av2_boxes, write_av2_boxes
from lt3d.convert.boxes2d import read_boxes2d_csv, read_boxes2d_txt_dir
from lt3d.convert.nuscenes_json import read_nuscenes_results, write_nuscenes_results
from lt3d.errors import LT3DError
from lt3d.taxonomy import load_taxonomy


def random_results(n_samples=5, seed=0, taxonomy="nuscenes-lt3d"):
    rng = np.random.default_rng(seed)
    classes = load_taxonomy(taxonomy).classes
    attrs = ["", "vehicle.moving", "pedestrian.standing", "cycle.with_rider"]
    results = {}
    for s in range(n_samples):
        token = f"sample{s:03d}"
        n = 0 if s == 2 else int(rng.integers(1, 8))  # one empty sample
        boxes = []
        for _ in range(n):
            q = rng.normal(size=4)  # arbitrary rotation, pitch and roll included
            q /= np.linalg.norm(q)
            boxes.append(
                {
                    "sample_token": token,
                    "translation": (rng.normal(size=3) * [300, 300, 2] + [400, 1100, 0]).tolist(),
                    "size": rng.uniform(0.2, 15, 3).tolist(),
                    "rotation": q.tolist(),
                    "velocity": (rng.normal(size=2) * 5).tolist(),
                    "detection_name": str(rng.choice(classes)),
                    "detection_score": float(rng.random()),
                    "attribute_name": str(rng.choice(attrs)),
                }
            )
        results[token] = boxes
    meta = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": True}
    return {"meta": meta, "results": results}


def test_nuscenes_json_parquet_json_round_trip_is_lossless(tmp_path, run_cli):
    doc = random_results()
    src = tmp_path / "in.json"
    src.write_text(json.dumps(doc))
    code, out, err = run_cli("convert", src, "-o", tmp_path / "t.parquet")
    assert code == 0, err
    code, out, err = run_cli("convert", tmp_path / "t.parquet", "-o", tmp_path / "back.json")
    assert code == 0, err
    back = json.loads((tmp_path / "back.json").read_text())
    assert back["meta"] == doc["meta"]
    assert list(back["results"]) == list(doc["results"])  # sample order, empty sample kept
    for token, boxes in doc["results"].items():
        assert len(back["results"][token]) == len(boxes)
        for a, b in zip(boxes, back["results"][token]):
            for key in ("translation", "size", "rotation", "velocity"):
                np.testing.assert_allclose(b[key], a[key], atol=1e-6, rtol=0)
            assert b["detection_name"] == a["detection_name"]
            assert b["attribute_name"] == a["attribute_name"]
            assert abs(b["detection_score"] - a["detection_score"]) < 1e-6


def test_size_order_and_yaw(tmp_path):
    doc = {
        "meta": {},
        "results": {
            "s": [
                {
                    "sample_token": "s",
                    "translation": [1, 2, 3],
                    "size": [2, 5, 1.5],
                    "rotation": [np.cos(0.3), 0, 0, np.sin(0.3)],
                    "velocity": [1, 2],
                    "detection_name": "car",
                    "detection_score": 0.5,
                    "attribute_name": "",
                }
            ]
        },
    }
    (tmp_path / "a.json").write_text(json.dumps(doc))
    table = read_nuscenes_results(tmp_path / "a.json")
    assert table.col("length")[0] == 5 and table.col("width")[0] == 2
    assert table.col("yaw")[0] == pytest.approx(0.6, abs=1e-6)
    assert table.col("attribute")[0] is None


def _box(doc):
    return doc["results"]["sample000"][0]


@pytest.mark.parametrize(
    "mutate, message",
    [
        (
            lambda d: _box(d).update(detection_name="unicorn"),
            "labels fit no built-in taxonomy (closest: 'nuscenes-lt3d' lacks unicorn)",
        ),
        (
            lambda d: _box(d).update(translation=[float("nan"), 0, 0]),
            "column 'x' has NaN/inf in 1 row(s): 0 (sample sample000)",
        ),
        (lambda d: _box(d).pop("size"), "sample sample000 box 0: missing size"),
        (lambda d: _box(d).update(size=[1, 1]), "sample sample000 box 0: 'size' is not a list of 3 numbers ([1, 1])"),
        (
            lambda d: _box(d).update(translation=3.0),
            "sample sample000 box 0: 'translation' is not a list of 3 numbers (3.0)",
        ),
        (lambda d: _box(d).update(detection_name=7), "sample sample000 box 0: 'detection_name' is not a string (7)"),
        (
            lambda d: d["results"]["sample000"].__setitem__(0, 5),
            "sample sample000 box 0: is not an object (a JSON int)",
        ),
        # A zero rotation quaternion would silently become yaw 0.
        (
            lambda d: _box(d).update(rotation=[0, 0, 0, 0]),
            "quaternion (qw, qx, qy, qz) is not unit length (zero or scaled) in 1 row(s): 0 (sample sample000)",
        ),
        (
            lambda d: _box(d).update(velocity=[float("inf"), 0]),
            "column 'vx' is infinite in 1 row(s): 0 (sample sample000)",
        ),
        (lambda d: _box(d).update(velocity=[1, "fast"]), "sample sample000 box 0: 'velocity' has a non-numeric entry"),
    ],
)
def test_bad_json_input_gives_clear_error_and_writes_nothing(tmp_path, run_cli, mutate, message):
    doc = random_results(n_samples=2)
    mutate(doc)
    src = tmp_path / "in.json"
    src.write_text(json.dumps(doc))
    out_path = tmp_path / "out.parquet"
    code, out, err = run_cli("convert", src, "-o", out_path)
    assert code == 1
    assert message in err and "Traceback" not in err, err
    assert not out_path.exists()


def test_a_sample_given_twice_is_refused(tmp_path, run_cli):
    """JSON readers keep the last of duplicate keys: the first copy's boxes would vanish silently."""
    doc = random_results(n_samples=2)
    text = json.dumps(doc)
    first = json.dumps(doc["results"]["sample000"])
    src = tmp_path / "dup.json"
    src.write_text(text.replace('"results": {', '"results": {"sample001": ' + first + ", ", 1))
    code, _, err = run_cli("convert", src, "-o", tmp_path / "out.parquet")
    assert code == 1 and "duplicate key(s) sample001" in err, err
    assert not (tmp_path / "out.parquet").exists()


def test_corrupt_json_and_same_output_as_input(tmp_path, run_cli):
    src = tmp_path / "in.json"
    src.write_text('{"results": {"s": [')
    code, _, err = run_cli("convert", src, "-o", tmp_path / "o.parquet")
    assert code == 1 and "not a readable JSON file" in err
    good = tmp_path / "t.parquet"
    src.write_text(json.dumps(random_results(2)))
    assert run_cli("convert", src, "-o", good)[0] == 0
    before = good.read_bytes()
    code, _, err = run_cli("convert", good, "-o", good)
    assert code == 1 and "refusing to overwrite an input" in err
    assert good.read_bytes() == before


def test_av2_feather_round_trip(tmp_path, av2_root):
    dts = read_av2_boxes(av2_root / "eval_toy" / "detections.feather")
    assert dts.frame.value == "ego" and dts.col("sample_token")[0].count(":") == 1
    write_av2_boxes(dts, tmp_path / "d.feather")
    original = feather.read_table(av2_root / "eval_toy" / "detections.feather")
    back = feather.read_table(tmp_path / "d.feather")
    for col in ("tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m", "qw", "qx", "qy", "qz", "score"):
        np.testing.assert_allclose(back.column(col).to_numpy(), original.column(col).to_numpy(), atol=1e-6)
    for col in ("log_id", "timestamp_ns", "category"):
        assert back.column(col).to_pylist() == original.column(col).to_pylist()
    write_av2_boxes(dts, tmp_path / "d.csv")
    again = read_av2_boxes(tmp_path / "d.csv")
    np.testing.assert_allclose(again.col("x"), dts.col("x"))


def test_av2_log_annotations(av2_root):
    log = av2_root / "sensor" / "val" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
    gt = read_av2_boxes(log / "annotations.feather", drop_unknown=True)
    assert gt.col("sample_token")[0].startswith("7fab2350-7eaf-3b7e-a39d-6937a4c1bede:")
    assert len(gt) == 11364 and not gt.has("score")
    assert set(gt.col("label")) <= set(load_taxonomy("av2").classes)


def test_boxes2d_text_files_and_csv(tmp_path):
    folder = tmp_path / "dets2d"
    folder.mkdir()
    (folder / "tokA@CAM_FRONT.txt").write_text("9 10 20 30 60 0.9\n16 0 0 5 5 0.25")  # no trailing newline
    (folder / "tokB@CAM_BACK.txt").write_text("")
    table = read_boxes2d_txt_dir(folder)
    assert list(table.col("label")) == ["child", "traffic_cone"]
    np.testing.assert_allclose(table.col("score"), [0.9, 0.25], rtol=1e-6)
    np.testing.assert_allclose(table.col("x2"), [30, 5])
    csv = tmp_path / "d.csv"
    csv.write_text("sample_token,camera,class_id,score,x1,y1,x2,y2\ntokA,CAM_FRONT,0,0.5,1,2,3,4\n")
    assert read_boxes2d_csv(csv).col("label")[0] == "car"
    (folder / "tokC@CAM_FRONT.txt").write_text("99 1 2 3 4 0.5\n")
    with pytest.raises(LT3DError, match="class_id 99 outside 0..17"):
        read_boxes2d_txt_dir(folder)


def test_info_and_validate_commands(tmp_path, run_cli):
    src = tmp_path / "in.json"
    src.write_text(json.dumps(random_results()))
    assert run_cli("convert", src, "-o", tmp_path / "t.parquet")[0] == 0
    code, out, err = run_cli("info", tmp_path / "t.parquet")
    assert code == 0 and "boxes3d" in out and "samples   5" in out and "score quantiles" in out
    code, out, _ = run_cli("validate", tmp_path / "t.parquet")
    assert code == 0 and out.startswith("ok:")
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"PAR1garbage")
    code, out, err = run_cli("validate", tmp_path / "t.parquet", bad)
    assert code == 1 and "not a readable Parquet file" in err


def test_json_export_requires_global_frame(tmp_path, av2_root):
    dts = read_av2_boxes(av2_root / "eval_toy" / "detections.feather")
    with pytest.raises(LT3DError, match="global frame"):
        write_nuscenes_results(dts, tmp_path / "x.json")


def _bad_parquet_cases(tmp_path):
    """(name, path, expected message) for every table problem the validator reports."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from lt3d.tables import Frame, TableKind, table_from_columns, write_parquet

    n = 3
    cols = {
        "sample_token": np.array(["a", "a", "b"], dtype=object),
        "label": np.array(["car", "adult", "child"], dtype=object),
        "score": np.array([0.5, 0.6, 0.7]),
        "x": np.zeros(n),
        "y": np.zeros(n),
        "z": np.zeros(n),
        "length": np.ones(n),
        "width": np.ones(n),
        "height": np.ones(n),
        "yaw": np.zeros(n),
        "vx": np.zeros(n),
        "vy": np.zeros(n),
    }
    good = table_from_columns(cols, TableKind.BOXES3D, frame=Frame.GLOBAL, taxonomy="nuscenes-lt3d").to_arrow()

    def variant(name, arrow):
        path = tmp_path / f"{name}.parquet"
        pq.write_table(arrow, path)
        return path

    def setcol(name, values):
        return good.set_column(good.column_names.index(name), name, pa.array(values))

    cases = [
        ("missing", variant("missing", good.drop_columns(["yaw"])), "missing column 'yaw'"),
        ("mistyped", variant("mistyped", setcol("y", ["0", "1", "2"])), "column 'y' has type string"),
        ("nan", variant("nan", setcol("z", [0.0, np.inf, 0.0])), "column 'z' has NaN/inf in 1 row(s): 1"),
        ("size", variant("size", setcol("width", np.array([1, 0, 1], np.float32))), "column 'width' must be > 0"),
        (
            "label",
            variant("label", setcol("label", ["car", "car", "ufo"])),
            "labels not in taxonomy 'nuscenes-lt3d': ufo",
        ),
        ("score", variant("score", setcol("score", np.array([0.5, np.nan, 0.1], np.float32))), "column 'score' is NaN"),
    ]
    cams = tmp_path / "cams.parquet"
    cam_cols = {
        "sample_token": ["a", "a"],
        "camera": ["CAM_FRONT", "CAM_FRONT"],
        "width": [10, 10],
        "height": [10, 10],
        "fx": [1.0, 1.0],
        "fy": [1.0, 1.0],
        "cx": [0.0, 0.0],
        "cy": [0.0, 0.0],
        "tx": [0.0, 0.0],
        "ty": [0.0, 0.0],
        "tz": [0.0, 0.0],
        "qw": [1.0, 1.0],
        "qx": [0.0, 0.0],
        "qy": [0.0, 0.0],
        "qz": [0.0, 0.0],
    }
    write_parquet(table_from_columns(cam_cols, TableKind.CAMERAS), cams)
    cases.append(("cameras", cams, "duplicate (sample_token, camera) rows: a / CAM_FRONT"))
    whole = variant("whole", good)
    truncated = tmp_path / "truncated.parquet"
    truncated.write_bytes(whole.read_bytes()[: len(whole.read_bytes()) // 2])
    cases.append(("truncated", truncated, "not a readable Parquet file"))
    return cases


def test_every_bad_table_gives_one_line_exit_1_and_no_output(tmp_path, run_cli):
    for name, path, message in _bad_parquet_cases(tmp_path):
        out = tmp_path / f"out_{name}.json"
        code, stdout, err = run_cli("convert", path, "-o", out) if name != "cameras" else run_cli("validate", path)
        assert code == 1, name
        assert message in err, (name, err)
        assert "Traceback" not in err and all(line.startswith("error: ") for line in error_lines(err))
        assert not out.exists()


def test_results_json_fast_and_tolerant_readers_agree(tmp_path, monkeypatch):
    """The msgspec path (valid files) and the tolerant path (NaN literals, malformed boxes) give
    the same table; a NaN velocity literal takes the tolerant path and still reads.
    """
    import lt3d.convert.nuscenes_json as nj

    doc = random_results(n_samples=12, seed=3)
    first = next(t for t, b in doc["results"].items() if b)
    doc["results"][first][0].pop("velocity")  # velocity is optional
    doc["results"][first][0]["attribute_name"] = ""
    src = tmp_path / "r.json"
    src.write_text(json.dumps(doc))
    fast = nj.read_nuscenes_results(src)
    assert nj._fast_columns(src) is not None
    monkeypatch.setattr(nj, "_fast_columns", lambda path: None)
    slow = nj.read_nuscenes_results(src)
    monkeypatch.undo()
    assert fast.data.schema == slow.data.schema and fast.samples == slow.samples and fast.extra == slow.extra
    for column in fast.columns:  # (assert_array_equal counts NaN equal to NaN)
        np.testing.assert_array_equal(fast.col(column), slow.col(column), err_msg=column)
    doc["results"][first][0]["velocity"] = [float("nan"), float("nan")]
    src.write_text(json.dumps(doc))  # json.dumps writes the NaN literal, which strict JSON parsers refuse
    assert nj._fast_columns(src) is None
    assert np.isnan(nj.read_nuscenes_results(src).col("vx")[0])


def test_taxonomy_is_inferred_for_files_that_do_not_say_theirs(tmp_path, run_cli):
    """A 10-class results JSON (as mmdetection3d writes it) converts without --taxonomy; a plain
    Parquet table's labels are checked against the taxonomy its labels fit; 'Car' fits none.
    """
    import pandas as pd

    doc = random_results(n_samples=4, seed=1, taxonomy="nuscenes")
    assert any(b["detection_name"] == "pedestrian" for bs in doc["results"].values() for b in bs)
    src = tmp_path / "mmdet3d.json"
    src.write_text(json.dumps(doc))
    code, out, err = run_cli("convert", src, "-o", tmp_path / "r.parquet")
    assert code == 0, err
    assert pq.read_schema(tmp_path / "r.parquet").metadata[b"lt3d.taxonomy"] == b"nuscenes"
    plain = pd.DataFrame(
        {
            "sample_token": ["a", "b"],
            "label": ["car", "Car"],
            "score": [0.5, 0.4],
            "x": [0.0, 1.0],
            "y": [0.0, 1.0],
            "z": [0.0, 0.0],
            "length": [4.0, 4.0],
            "width": [2.0, 2.0],
            "height": [1.5, 1.5],
            "yaw": [0.0, 0.0],
            "vx": [0.0, 0.0],
            "vy": [0.0, 0.0],
        }
    )
    plain.to_parquet(tmp_path / "plain.parquet")
    code, _, err = run_cli(
        "filter",
        "--lidar",
        tmp_path / "plain.parquet",
        "--rgb",
        tmp_path / "plain.parquet",
        "-o",
        tmp_path / "f.parquet",
    )
    assert code == 1 and "labels fit no built-in taxonomy" in err and "lacks Car" in err
    assert not (tmp_path / "f.parquet").exists()
    plain.assign(label=["car", "truck"]).to_parquet(tmp_path / "plain_ok.parquet")
    code, _, err = run_cli(
        "filter",
        "--lidar",
        tmp_path / "plain_ok.parquet",
        "--rgb",
        tmp_path / "plain_ok.parquet",
        "-o",
        tmp_path / "f.parquet",
        "-q",
    )
    assert code == 0, err


@pytest.mark.parametrize(
    "given, actual", [("nuscenes-json", "parquet"), ("parquet", "nuscenes-json"), ("av2-feather", "nuscenes-json")]
)
def test_a_wrong_from_is_named_as_the_cause(tmp_path, run_cli, given, actual):
    """A wrong --from used to be blamed on the file ('not a readable JSON file')."""
    doc = random_results(n_samples=1)
    (tmp_path / "r.json").write_text(json.dumps(doc))
    src = tmp_path / "r.json"
    if actual == "parquet":
        code, _, err = run_cli("convert", src, "-o", tmp_path / "r.parquet")
        assert code == 0, err
        src = tmp_path / "r.parquet"
    code, _, err = run_cli("convert", src, "--from", given, "-o", tmp_path / "out.feather")
    assert code == 1 and f"--from {given} was given, but the file is {actual}" in err, err
    assert not (tmp_path / "out.feather").exists()


def test_info_does_not_suggest_an_option_it_lacks(tmp_path, run_cli):
    (tmp_path / "t.txt").write_text("x")
    code, _, err = run_cli("info", tmp_path / "t.txt")
    assert code == 1 and "cannot tell the format" in err and "--from" not in err, err


def test_the_format_registry_answers_every_lookup(tmp_path):
    """FORMATS has every format; what a file is read as and a path written as, by hand."""
    from pathlib import Path

    from lt3d.convert.formats import FORMATS, Fmt, input_format, output_format
    from lt3d.tables.schema import TableKind

    assert set(FORMATS) == set(Fmt)
    assert output_format(Path("a.json")) is Fmt.nuscenes_json
    assert output_format(Path("a.json"), TableKind.BOXES2D) is Fmt.coco
    assert output_format(Path("a.pq"), TableKind.FRAMES) is Fmt.parquet
    assert output_format(Path("a.arrow")) is Fmt.av2_feather and output_format(Path("a.csv")) is Fmt.av2_csv
    files = {
        "two_d.csv": ("sample_token,camera,x1,y1,x2,y2,label,score\n", Fmt.boxes2d_csv),
        "av2.csv": ("log_id,timestamp_ns,tx_m\n", Fmt.av2_csv),
        "list.json": ('[{"image_id": 1}]', Fmt.coco),
        "coco.json": ('{"images": [], "annotations": []}', Fmt.coco),
        "nus.json": ('{"meta": {}, "results": {}}', Fmt.nuscenes_json),
        "r.pkl": ("", Fmt.mmdet3d_pkl),
    }
    for name, (text, fmt) in files.items():
        (tmp_path / name).write_text(text)
        assert input_format(tmp_path / name) is fmt, name
    (tmp_path / "txt").mkdir()
    assert input_format(tmp_path / "txt") is Fmt.boxes2d_txt

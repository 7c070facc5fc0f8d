"""Table I/O, metadata, validation (every problem at once) and atomic, non-overwriting writes."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from helpers import error_lines

from lt3d.errors import LT3DError
from lt3d.tables import Frame, TableKind, read_parquet, table_from_columns, write_parquet


def boxes(n=4, labels=("car", "adult", "child", "debris"), **overrides):
    rng = np.random.default_rng(0)
    cols = {
        "sample_token": np.array([f"s{i % 2}" for i in range(n)], dtype=object),
        "label": np.array([labels[i % len(labels)] for i in range(n)], dtype=object),
        "score": rng.random(n),
        "x": rng.normal(size=n) * 10,
        "y": rng.normal(size=n) * 10,
        "z": rng.normal(size=n),
        "length": np.full(n, 4.0),
        "width": np.full(n, 2.0),
        "height": np.full(n, 1.5),
        "yaw": rng.uniform(-np.pi, np.pi, n),
        "vx": np.full(n, np.nan),
        "vy": np.zeros(n),
        "my_extra": np.arange(n),
    }
    cols.update(overrides)
    return table_from_columns(
        cols,
        TableKind.BOXES3D,
        frame=Frame.GLOBAL,
        taxonomy="nuscenes-lt3d",
        provenance=({"tool": "test"},),
        samples=("s0", "s1", "s_empty"),
    )


def test_roundtrip_keeps_types_metadata_and_extra_columns(tmp_path):
    table = boxes()
    path = tmp_path / "t.parquet"
    write_parquet(table, path)
    back = read_parquet(path)
    assert back.kind is TableKind.BOXES3D and back.frame is Frame.GLOBAL and back.taxonomy == "nuscenes-lt3d"
    assert back.samples == ("s0", "s1", "s_empty") and back.provenance == ({"tool": "test"},)
    assert back.data.schema.field("score").type == pa.float32()
    assert back.data.schema.field("x").type == pa.float64()
    np.testing.assert_array_equal(back.col("my_extra"), np.arange(4))
    assert list(path.parent.iterdir()) == [path]  # no temp file left behind


@pytest.mark.parametrize("seed", range(5))
def test_string_codes_equal_a_python_lookup_for_plain_and_dictionary_columns(seed):
    """Codes of plain and dictionary-encoded chunked columns (nulls, empty and all-null chunks,
    values outside the list) equal ``values.index(v)`` or -1, computed row by row here.
    """
    from lt3d.tables.table import string_codes

    rng = np.random.default_rng(seed)
    pool = ["a", "bb", "c", "d", None]
    chunks = [[pool[i] for i in rng.integers(0, 5, rng.integers(0, 30))] for _ in range(4)] + [[None, None], []]
    values = [v for v in ("bb", "d", "zz", "a") if rng.random() < 0.8]
    expected = [values.index(v) if v in values else -1 for chunk in chunks for v in chunk]
    plain = pa.chunked_array([pa.array(c, pa.string()) for c in chunks])
    coded = pa.chunked_array([pa.array(c, pa.string()).dictionary_encode() for c in chunks])
    assert string_codes(plain, values).tolist() == expected
    assert string_codes(coded, values).tolist() == expected


def test_dictionary_strings_read_as_codes_decode_and_write_back_plain(tmp_path):
    """``dictionary_strings=True`` keeps string columns as dictionary codes in memory; values,
    validation and the file written back are those of a plain read.
    """
    table = boxes(n=40, attribute=np.array([["", "vehicle.moving"][i % 2] for i in range(40)], dtype=object))
    path = tmp_path / "t.parquet"
    pq.write_table(table.to_arrow(), path, row_group_size=16)  # several row groups: one dictionary each
    plain, coded = read_parquet(path), read_parquet(path, dictionary_strings=True)
    assert pa.types.is_dictionary(coded.data.schema.field("sample_token").type)
    assert pa.types.is_dictionary(coded.data.schema.field("label").type)
    for name in ("sample_token", "label", "attribute"):
        assert list(coded.col(name)) == list(plain.col(name)) == list(table.col(name))
    write_parquet(coded.filter(np.arange(40) % 3 == 0), tmp_path / "out.parquet")
    back = pq.read_table(tmp_path / "out.parquet")
    assert back.schema.field("label").type == pa.string()
    assert back.column("label").to_pylist() == [table.col("label")[i] for i in range(0, 40, 3)]
    from lt3d.tables.table import Table

    merged = Table.concat([coded, plain])
    assert merged.data.schema.field("sample_token").type == pa.string() and len(merged) == 80
    bad = table.to_arrow().set_column(1, "label", pa.array(["car", "unicorn"] * 20))
    pq.write_table(bad, tmp_path / "bad.parquet")
    with pytest.raises(LT3DError) as info:
        read_parquet(tmp_path / "bad.parquet", dictionary_strings=True)
    assert any("unicorn" in p and "20 row(s): 1 (sample s1)" in p for p in info.value.problems)


def test_validation_reports_every_problem(tmp_path):
    table = boxes(
        x=np.array([0.0, np.nan, 1.0, 2.0]),
        length=np.array([4.0, 4.0, -1.0, 4.0]),
        label=np.array(["car", "unicorn", "child", "debris"], dtype=object),
        score=np.array([0.1, 0.2, np.nan, 0.3]),
    )
    data = table.to_arrow().drop_columns(["vy"])
    path = tmp_path / "bad.parquet"
    pq.write_table(data, path)
    with pytest.raises(LT3DError) as info:
        read_parquet(path)
    lines = info.value.problems
    assert any("missing column 'vy'" in p for p in lines)
    assert any("'x' has NaN/inf in 1 row(s): 1" in p for p in lines)
    assert any("'length' must be > 0" in p and ": 2" in p for p in lines)
    assert any("'score' is NaN in 1 row(s): 2" in p for p in lines)
    assert any("unicorn" in p and "nuscenes-lt3d" in p for p in lines)


def test_mistyped_column_is_reported(tmp_path):
    table = boxes()
    data = table.to_arrow()
    data = data.set_column(data.column_names.index("x"), "x", pa.array(["a", "b", "c", "d"]))
    path = tmp_path / "bad.parquet"
    pq.write_table(data, path)
    with pytest.raises(LT3DError, match="column 'x' has type string, expected double"):
        read_parquet(path)


def test_corrupt_and_truncated_files(tmp_path):
    path = tmp_path / "t.parquet"
    write_parquet(boxes(), path)
    truncated = tmp_path / "trunc.parquet"
    truncated.write_bytes(path.read_bytes()[:100])
    with pytest.raises(LT3DError, match="not a readable Parquet file"):
        read_parquet(truncated)
    garbage = tmp_path / "garbage.parquet"
    garbage.write_text("hello")
    with pytest.raises(LT3DError, match="not a readable Parquet file"):
        read_parquet(garbage)


def test_duplicate_camera_rows_are_reported(tmp_path):
    cols = {
        "sample_token": np.array(["s", "s"], dtype=object),
        "camera": np.array(["CAM_FRONT"] * 2, dtype=object),
        "width": [1600, 1600],
        "height": [900, 900],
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
    path = tmp_path / "cams.parquet"
    write_parquet(table_from_columns(cols, TableKind.CAMERAS), path)
    with pytest.raises(LT3DError, match=r"duplicate \(sample_token, camera\) rows: s / CAM_FRONT"):
        read_parquet(path)


def test_wrong_kind_is_refused(tmp_path):
    path = tmp_path / "t.parquet"
    write_parquet(boxes(), path)
    with pytest.raises(LT3DError, match="is a boxes3d table, expected cameras"):
        read_parquet(path, TableKind.CAMERAS)


def test_table_ops_are_pure():
    table = boxes()
    kept = table.filter(np.array([True, False, True, False]))
    assert len(kept) == 2 and len(table) == 4
    assert kept.samples == table.samples


def test_pandas_round_trip_and_validation():
    pd = pytest.importorskip("pandas")
    from lt3d.errors import LT3DError
    from lt3d.tables import TableKind
    from lt3d.tables.table import Table

    frame = pd.DataFrame(
        {
            "sample_token": ["a", "a", "b"],
            "label": ["car", "child", "car"],
            "score": [0.9, 0.5, 0.1],
            "x": [1.0, 2.0, 3.0],
            "y": [0.0, 1.0, 2.0],
            "z": [0.0, 0.0, 0.0],
            "length": [4.0, 0.5, 4.0],
            "width": [2.0, 0.5, 2.0],
            "height": [1.5, 1.0, 1.5],
            "yaw": [0.0, 0.1, 0.2],
            "vx": [0.0, 0.0, 0.0],
            "vy": [0.0, 0.0, 0.0],
        }
    )
    table = Table.from_pandas(frame, TableKind.BOXES3D, taxonomy="nuscenes-lt3d")
    assert len(table) == 3 and table.taxonomy == "nuscenes-lt3d"
    back = table.to_pandas()
    assert list(back["label"]) == ["car", "child", "car"] and np.allclose(back["x"], [1, 2, 3])
    with pytest.raises(LT3DError, match="labels not in"):
        Table.from_pandas(frame.assign(label=["car", "Car", "car"]), TableKind.BOXES3D, taxonomy="nuscenes-lt3d")


# --- plain Parquet (no lt3d metadata) and corrupt metadata (hardening §5, §6) -----------------


def _plain(small_tables, tmp_path, name: str, src: str) -> str:
    """A copy of one of the small tables without its lt3d metadata, as pandas/polars would write it."""
    path = tmp_path / name
    pq.write_table(pq.read_table(small_tables / src).replace_schema_metadata(None), path)
    return str(path)


PLAIN = {
    "boxes3d": "lidar.parquet",
    "boxes2d": "b2d.parquet",
    "cameras": "gt/cameras.parquet",
    "frames": "gt/frames.parquet",
}


@pytest.mark.parametrize("kind", list(PLAIN))
@pytest.mark.parametrize("command", ["info", "validate", "convert"])
def test_every_table_command_accepts_plain_parquet_and_infers_the_kind(small_tables, run_cli, tmp_path, kind, command):
    plain = _plain(small_tables, tmp_path, "plain.parquet", PLAIN[kind])
    rows = pq.read_metadata(plain).num_rows
    args = {
        "info": ["info", plain, "--json"],
        "validate": ["validate", plain],
        "convert": ["convert", plain, "-o", tmp_path / "out.parquet"],
    }[command]
    code, out, err = run_cli(*args)
    assert code == 0, err
    if command == "info":
        import json

        summary = json.loads(out)
        assert summary["kind"] == kind and summary["rows"] == rows
    elif command == "validate":
        assert f"ok: {plain} ({kind}, {rows} rows)" in out
    else:
        assert read_parquet(tmp_path / "out.parquet").kind.value == kind


def test_kind_override_and_the_errors_of_inference(small_tables, run_cli, tmp_path):
    plain = _plain(small_tables, tmp_path, "plain.parquet", "lidar.parquet")
    code, _, err = run_cli("validate", plain, "--kind", "cameras")
    assert code == 1 and "missing column 'fx'" in err
    # Columns of no kind: the closest kind and what it lacks.
    pq.write_table(
        pa.table({"sample_token": ["a"], "label": ["car"], "x1": [0.0], "y1": [0.0]}), tmp_path / "odd.parquet"
    )
    code, _, err = run_cli("info", tmp_path / "odd.parquet")
    assert code == 1 and "fit no table kind (closest: boxes2d, which lacks camera, score, x2, y2)" in err, err
    # Columns of two kinds at once: ambiguous, --kind decides.
    both = pq.read_table(small_tables / "b2d.parquet").replace_schema_metadata(None)
    for name in ("x", "y", "z", "length", "width", "height", "yaw", "vx", "vy"):
        both = both.append_column(name, pa.array(np.ones(both.num_rows)))
    pq.write_table(both, tmp_path / "both.parquet")
    code, _, err = run_cli("info", tmp_path / "both.parquet")
    assert code == 1 and "fit several kinds (boxes3d, boxes2d); pass --kind" in err, err
    code, out, err = run_cli("validate", tmp_path / "both.parquet", "--kind", "boxes2d")
    assert code == 0 and "(boxes2d," in out, err


def test_rescore_takes_plain_2d_and_camera_tables(small_tables, run_cli, tmp_path):
    b2d = _plain(small_tables, tmp_path, "b2d.parquet", "b2d.parquet")
    cams = _plain(small_tables, tmp_path, "cams.parquet", "gt/cameras.parquet")
    for boxes2d, cameras, out in (
        (small_tables / "b2d.parquet", small_tables / "gt/cameras.parquet", "lt3d"),
        (b2d, cams, "plain"),
    ):
        code, _, err = run_cli(
            "rescore",
            "--lidar",
            small_tables / "lidar.parquet",
            "--boxes2d",
            boxes2d,
            "--cameras",
            cameras,
            "-o",
            tmp_path / f"{out}.parquet",
            "-q",
        )
        assert code == 0, err
    np.testing.assert_array_equal(
        read_parquet(tmp_path / "plain.parquet").col("score"), read_parquet(tmp_path / "lt3d.parquet").col("score")
    )


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("lt3d.frame", b"sideways", "corrupt lt3d metadata 'lt3d.frame' ('sideways', expected global or ego)"),
        ("lt3d.provenance", b"{not json", "corrupt lt3d metadata 'lt3d.provenance' (not JSON"),
        ("lt3d.provenance", b"[1, 2]", "corrupt lt3d metadata 'lt3d.provenance' (expected a list of objects)"),
        ("lt3d.samples", b'{"a": 1}', "corrupt lt3d metadata 'lt3d.samples' (a JSON dict, expected a list)"),
        ("lt3d.samples", b"[1, 2]", "corrupt lt3d metadata 'lt3d.samples' (expected a list of sample tokens)"),
        ("lt3d.taxonomy", b"klingon", "lt3d metadata 'lt3d.taxonomy': unknown taxonomy 'klingon'"),
        ("lt3d.kind", b"spaceship", "unknown table kind 'spaceship' in metadata"),
        ("lt3d.extra", b"\xff\xfe", "corrupt lt3d metadata 'lt3d.extra' (not UTF-8)"),
    ],
)
def test_corrupt_metadata_is_one_line_naming_the_key(tmp_path, run_cli, key, value, message):
    path = tmp_path / "t.parquet"
    write_parquet(boxes(), path)
    data = pq.read_table(path)
    pq.write_table(data.replace_schema_metadata({**data.schema.metadata, key.encode(): value}), path)
    code, _, err = run_cli("info", path)
    assert code == 1 and error_lines(err)[0].startswith(f"error: {path}: ") and message in err, err
    assert len(error_lines(err)) == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    "kind, src, column, value, message",
    [
        ("boxes2d", "b2d.parquet", "x2", -1.0, "inverted box (x2 < x1)"),
        ("cameras", "gt/cameras.parquet", "qw", 0.0, "quaternion (qw, qx, qy, qz) is not unit length"),
        (
            "frames",
            "gt/frames.parquet",
            "ego_qw",
            2.0,
            "quaternion (ego_qw, ego_qx, ego_qy, ego_qz) is not unit length",
        ),
        ("boxes3d", "lidar.parquet", "vy", float("-inf"), "column 'vy' is infinite"),
    ],
)
def test_values_that_make_stages_silently_wrong_are_refused(small_tables, tmp_path, kind, src, column, value, message):
    data = pq.read_table(small_tables / src)
    values = data.column(column).to_numpy().copy()
    values[0] = value
    if column in ("qw", "ego_qw"):
        for other in (c for c in data.column_names if c[-2:] in ("qx", "qy", "qz")):
            data = data.set_column(data.column_names.index(other), other, pa.array(np.zeros(len(values))))
    data = data.set_column(data.column_names.index(column), column, pa.array(values, data.schema.field(column).type))
    pq.write_table(data, tmp_path / "bad.parquet")
    token = data.column("sample_token")[0].as_py()
    with pytest.raises(LT3DError) as info:
        read_parquet(tmp_path / "bad.parquet", TableKind(kind))
    assert any(message in p and f"0 (sample {token})" in p for p in info.value.problems), info.value.problems


@pytest.mark.parametrize("encoding", ["plain", "dictionary", "dictionary per chunk"])
def test_sample_list_of_an_undeclared_table_is_first_appearance_order(encoding):
    """Tables from pandas declare no samples: the list is the tokens in first-appearance order
    (oracle: a Python dict over the tokens), whatever the column's encoding and chunking.
    """
    import pyarrow as pa

    from lt3d.tables.schema import TableKind
    from lt3d.tables.table import Table

    rng = np.random.default_rng(1)
    tokens = np.repeat([f"s{i:04d}" for i in rng.permutation(300)], 7)
    rng.shuffle(tokens)
    chunks = [pa.array(tokens[:1000].tolist()), pa.array(tokens[1000:].tolist())]
    if encoding == "dictionary":
        column = pa.chunked_array(chunks).dictionary_encode()
    elif encoding == "dictionary per chunk":
        column = pa.chunked_array([c.dictionary_encode() for c in chunks])
    else:
        column = pa.chunked_array(chunks)
    table = Table(pa.table({"sample_token": column}), TableKind.BOXES3D)
    assert table.sample_list() == tuple(dict.fromkeys(tokens.tolist()))

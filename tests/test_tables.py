"""Table I/O, metadata, validation (every problem at once) and atomic, non-overwriting writes."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lt3d.errors import LT3DError
from lt3d.tables import Frame, TableKind, read_parquet, table_from_columns, write_parquet


def boxes(n=4, labels=("car", "adult", "child", "debris"), **overrides):
    rng = np.random.default_rng(0)
    cols = {
        "sample_token": np.array([f"s{i % 2}" for i in range(n)], dtype=object),
        "label": np.array([labels[i % len(labels)] for i in range(n)], dtype=object),
        "score": rng.random(n),
        "x": rng.normal(size=n) * 10, "y": rng.normal(size=n) * 10, "z": rng.normal(size=n),
        "length": np.full(n, 4.0), "width": np.full(n, 2.0), "height": np.full(n, 1.5),
        "yaw": rng.uniform(-np.pi, np.pi, n), "vx": np.full(n, np.nan), "vy": np.zeros(n),
        "my_extra": np.arange(n),
    }
    cols.update(overrides)
    return table_from_columns(cols, TableKind.BOXES3D, frame=Frame.GLOBAL, taxonomy="nuscenes-lt3d",
                              provenance=({"tool": "test"},), samples=("s0", "s1", "s_empty"))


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


def test_validation_reports_every_problem(tmp_path):
    table = boxes(x=np.array([0.0, np.nan, 1.0, 2.0]), length=np.array([4.0, 4.0, -1.0, 4.0]),
                  label=np.array(["car", "unicorn", "child", "debris"], dtype=object),
                  score=np.array([0.1, 0.2, np.nan, 0.3]))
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
    cols = {"sample_token": np.array(["s", "s"], dtype=object), "camera": np.array(["CAM_FRONT"] * 2, dtype=object),
            "width": [1600, 1600], "height": [900, 900], "fx": [1.0, 1.0], "fy": [1.0, 1.0], "cx": [0.0, 0.0],
            "cy": [0.0, 0.0], "tx": [0.0, 0.0], "ty": [0.0, 0.0], "tz": [0.0, 0.0], "qw": [1.0, 1.0],
            "qx": [0.0, 0.0], "qy": [0.0, 0.0], "qz": [0.0, 0.0]}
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
    with pytest.raises(TypeError):
        iter(table)


def test_pandas_round_trip_and_validation():
    pd = pytest.importorskip("pandas")
    from lt3d.errors import LT3DError
    from lt3d.tables import TableKind
    from lt3d.tables.table import Table

    frame = pd.DataFrame({"sample_token": ["a", "a", "b"], "label": ["car", "child", "car"], "score": [0.9, 0.5, 0.1],
                          "x": [1.0, 2.0, 3.0], "y": [0.0, 1.0, 2.0], "z": [0.0, 0.0, 0.0], "length": [4.0, 0.5, 4.0],
                          "width": [2.0, 0.5, 2.0], "height": [1.5, 1.0, 1.5], "yaw": [0.0, 0.1, 0.2],
                          "vx": [0.0, 0.0, 0.0], "vy": [0.0, 0.0, 0.0]})
    table = Table.from_pandas(frame, TableKind.BOXES3D, taxonomy="nuscenes-lt3d")
    assert len(table) == 3 and table.taxonomy == "nuscenes-lt3d"
    back = table.to_pandas()
    assert list(back["label"]) == ["car", "child", "car"] and np.allclose(back["x"], [1, 2, 3])
    with pytest.raises(LT3DError, match="labels not in"):
        Table.from_pandas(frame.assign(label=["car", "Car", "car"]), TableKind.BOXES3D, taxonomy="nuscenes-lt3d")

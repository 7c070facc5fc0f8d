"""A Table in the data-science stack: short reprs, column access, per-sample iteration, and Arrow
interop (pyarrow, polars, pandas, DuckDB) that keeps kind, frame, taxonomy, provenance and samples.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from lt3d.errors import LT3DError
from lt3d.tables import Frame, Table, TableKind, table_from_columns


def boxes(n: int = 9, samples: tuple[str, ...] = ("s0", "s1", "s_empty", "s2")) -> Table:
    rng = np.random.default_rng(1)
    filled = [s for s in samples if s != "s_empty"]
    return table_from_columns(
        {
            "sample_token": np.array([filled[(i * 7) % len(filled)] for i in range(n)], dtype=object),
            "label": np.array(["car", "child", "debris"] * (n // 3) + ["car"] * (n % 3), dtype=object),
            "score": rng.random(n),
            "x": rng.normal(size=n),
            "y": rng.normal(size=n),
            "z": rng.normal(size=n),
            "length": np.full(n, 4.0),
            "width": np.full(n, 2.0),
            "height": np.full(n, 1.5),
            "yaw": np.zeros(n),
            "vx": np.zeros(n),
            "vy": np.zeros(n),
            "my_extra": np.arange(n),
        },
        TableKind.BOXES3D,
        frame=Frame.GLOBAL,
        taxonomy="nuscenes-lt3d",
        provenance=({"tool": "test", "n": n},),
        samples=samples,
    )


def assert_same(a: Table, b: Table) -> None:
    assert (a.kind, a.frame, a.taxonomy, a.provenance, a.samples) == (
        b.kind,
        b.frame,
        b.taxonomy,
        b.provenance,
        b.samples,
    )
    assert a.columns == b.columns
    for c in a.columns:
        np.testing.assert_array_equal(a.col(c), b.col(c))


def test_repr_is_short_whatever_the_size():
    n = 50_000
    big = boxes(n, samples=tuple(f"sample-token-{i:032d}" for i in range(2000)))
    text = repr(big)
    assert len(text) <= 1000, len(text)
    assert text.startswith("Table(boxes3d, frame=global, taxonomy=nuscenes-lt3d, 50,000 rows, 2000 samples")
    assert "score: float" in text and f"{n - 3:,} more rows" in text
    html = big._repr_html_()
    assert len(html) <= 3000 and html.count("<tr>") == 1 + 3 and "50,000 rows" in html


def test_getitem_is_a_numpy_column_and_bad_keys_say_why():
    t = boxes()
    np.testing.assert_array_equal(t["score"], t.data.column("score").to_numpy())
    assert t["label"].dtype == object and list(t["label"][:3]) == ["car", "child", "debris"]
    with pytest.raises(LT3DError, match="no column 'nope' .*it has: sample_token, label"):
        t["nope"]
    with pytest.raises(LT3DError, match="indexed by a column name.*not a int"):
        t[0]


def test_iteration_yields_each_declared_sample_with_its_rows():
    t = boxes(20)
    seen = list(t)
    assert [token for token, _ in seen] == list(t.samples)
    tokens = t.col("sample_token")
    for token, rows in seen:
        expected = np.flatnonzero(tokens == token)  # brute force: the rows of that token, in order
        np.testing.assert_array_equal(rows.col("my_extra"), t.col("my_extra")[expected])
        assert rows.samples == t.samples and rows.taxonomy == t.taxonomy
    assert dict((k, len(v)) for k, v in seen)["s_empty"] == 0


def test_arrow_stream_keeps_the_metadata_and_reads_back():
    t = boxes()
    arrow = pa.table(t)
    assert arrow.equals(t.to_arrow()) and arrow.schema.metadata[b"lt3d.kind"] == b"boxes3d"
    assert_same(Table.from_arrow(arrow), t)
    assert_same(Table.from_arrow(t), t)  # any object with __arrow_c_stream__
    with pytest.raises(LT3DError, match="is a boxes3d table, expected frames"):
        Table.from_arrow(arrow, TableKind.FRAMES)
    with pytest.raises(LT3DError, match="needs a pyarrow Table .* not a list"):
        Table.from_arrow([1, 2])
    plain = arrow.replace_schema_metadata(None)
    back = Table.from_arrow(plain)  # no metadata: kind from the columns, taxonomy from the labels
    assert back.kind is TableKind.BOXES3D and back.taxonomy == "nuscenes-lt3d" and back.samples is None
    bad = plain.set_column(1, "label", pa.array(["Car"] * len(t)))
    with pytest.raises(LT3DError, match="Arrow table"):
        Table.from_arrow(bad)


def test_polars_takes_the_table_and_gives_it_back():
    pl = pytest.importorskip("polars", reason="polars is in the dev extra")
    t = boxes()
    frame = pl.DataFrame(t)
    assert frame.height == len(t) and frame["score"].to_list() == pytest.approx(t.col("score").tolist())
    assert t.to_polars().equals(frame)
    assert_same(Table.from_polars(frame, like=t), t)
    plain = Table.from_polars(frame)
    assert plain.kind is TableKind.BOXES3D and plain.frame is None
    assert Table.from_polars(frame, frame="global", taxonomy="nuscenes-lt3d").frame is Frame.GLOBAL
    with pytest.raises(LT3DError, match="unknown metadata colour"):
        Table.from_polars(frame, colour="red")
    with pytest.raises(LT3DError, match="needs a polars DataFrame, not a dict"):
        Table.from_polars({"a": 1})


def test_pandas_keeps_the_metadata_in_attrs():
    pytest.importorskip("pandas", reason="pandas is in the dev extra")
    t = boxes()
    frame = t.to_pandas()
    assert frame.attrs["lt3d"]["frame"] == "global" and frame.attrs["lt3d"]["samples"] == list(t.samples)
    assert list(frame["label"]) == list(t.col("label"))
    assert_same(Table.from_pandas(frame), t)
    assert Table.from_pandas(frame, frame="ego").frame is Frame.EGO


def test_duckdb_queries_the_table_without_pandas():
    duckdb = pytest.importorskip("duckdb", reason="duckdb is in the dev extra")
    t = boxes(30)
    con = duckdb.connect()
    con.register("boxes", pa.table(t))
    rows = con.execute("select label, count(*) from boxes group by label order by label").fetchall()
    labels, counts = np.unique(t.col("label").astype(str), return_counts=True)
    assert rows == list(zip(labels.tolist(), counts.tolist()))

"""The commands' file-level functions from Python (``lt3d.eval_files``, ``lt3d.fusion.files``):
their output rules hold before any file is read, their messages name the call's parameters, a
report folder appears whole or not at all, and what they write is what the in-memory calls give.
"""

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from lt3d.errors import LT3DError


def _user_folder(path: Path) -> Path:
    path.mkdir()
    (path / "notes.txt").write_text("mine")
    return path


def test_evaluate_files_refuses_a_used_report_folder_before_reading_anything(small_tables, tmp_path):
    from lt3d.eval_files import evaluate_files

    out = _user_folder(tmp_path / "report")
    # The predictions do not exist: the refusal must come first, naming the parameter, not a flag.
    with pytest.raises(LT3DError, match="`overwrite=True`") as raised:
        evaluate_files(small_tables / "gt", tmp_path / "absent.parquet", out)
    assert "--" not in str(raised.value)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_evaluate_files_writes_what_evaluate_returns_and_says_the_inferred_protocol(small_tables, tmp_path):
    import lt3d
    from lt3d.eval_files import evaluate_files

    said: list[str] = []
    result = evaluate_files(
        small_tables / "gt", small_tables / "lidar.parquet", tmp_path / "r", plots="none", notice=said.append
    )
    assert len(said) == 1 and said[0].startswith(f"protocol {result.cfg.name} (")
    assert "`protocol` chooses another" in said[0] and result.protocol_inferred
    gt = lt3d.read_gt(small_tables / "gt")
    direct = lt3d.evaluate(
        gt.table("gt"),
        lt3d.read_table(small_tables / "lidar.parquet"),
        result.cfg.name,
        frames=gt.frames,
        bike_racks=gt.bike_racks,
    )
    written = json.loads((tmp_path / "r" / "metrics_summary.json").read_text())
    assert written["mean_ap"] == pytest.approx(direct.summary["mean_ap"], abs=1e-12)
    assert written["lt3d"]["protocol_inferred"] == result.protocol_inferred
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == sorted(p.name for p in result.written)
    assert all(p.parent == tmp_path / "r" and p.is_file() for p in result.written)  # where they stand now


def test_sweep_files_checks_radii_by_parameter_name_and_leaves_no_folder_on_failure(small_tables, tmp_path):
    from lt3d.fusion.files import sweep_files

    with pytest.raises(LT3DError, match="`radii_m`"):
        sweep_files(
            small_tables / "lidar.parquet", small_tables / "rgb.parquet", small_tables / "gt", tmp_path / "s", [1, -2]
        )
    with pytest.raises(LT3DError):  # an RGB file that is no table: fails after the GT is read
        (tmp_path / "rgb.parquet").write_text("not parquet")
        sweep_files(small_tables / "lidar.parquet", tmp_path / "rgb.parquet", small_tables / "gt", tmp_path / "s", [1])
    assert not (tmp_path / "s").exists()
    result, written = sweep_files(
        small_tables / "lidar.parquet",
        small_tables / "rgb.parquet",
        small_tables / "gt",
        tmp_path / "s",
        [1, 2],
        workers=1,
    )
    assert result.radii == (None, 1.0, 2.0) and all(p.parent == tmp_path / "s" and p.is_file() for p in written)


def test_sweep_files_reads_the_lidar_table_once_when_it_infers_the_protocol(small_tables, tmp_path, monkeypatch):
    """The inferred protocol's sweep is the named protocol's, from one read of the LiDAR table."""
    import lt3d.convert.formats as formats
    from lt3d.fusion.files import sweep_files

    read, reads, notices = formats.read_boxes3d, [], []
    monkeypatch.setattr(formats, "read_boxes3d", lambda path, **kw: reads.append(Path(path)) or read(path, **kw))
    files = (small_tables / "lidar.parquet", small_tables / "rgb.parquet", small_tables / "gt")
    inferred, _ = sweep_files(*files, tmp_path / "inferred", [1, 4], workers=1, notice=notices.append)
    assert reads.count(files[0]) == 1, reads  # (read_rgb_boxes3d reads the RGB table through it too)
    assert len(notices) == 1 and notices[0].startswith("protocol nuscenes-lt3d ("), notices
    named, _ = sweep_files(*files, tmp_path / "named", [1, 4], protocol="nuscenes-lt3d", workers=1)
    assert inferred.groups == named.groups and inferred.kept == named.kept


def test_ensemble_files_never_writes_over_an_input(small_tables, tmp_path):
    from lt3d.fusion.ensemble import Ensemble
    from lt3d.fusion.files import ensemble_files

    lidar = tmp_path / "lidar.parquet"
    lidar.write_bytes((small_tables / "lidar.parquet").read_bytes())
    before = lidar.read_bytes()
    with pytest.raises(LT3DError):
        ensemble_files(Ensemble(), [lidar, small_tables / "rgb.parquet"], lidar, overwrite=True)
    assert lidar.read_bytes() == before
    result, boxes_in = ensemble_files(Ensemble(), [lidar, small_tables / "rgb.parquet"], tmp_path / "fused.parquet")
    assert boxes_in == pq.read_metadata(lidar).num_rows + pq.read_metadata(small_tables / "rgb.parquet").num_rows
    assert pq.read_metadata(tmp_path / "fused.parquet").num_rows == len(result.table) > 0

"""Bring your own results (#46): plausible-but-wrong numbers refused or said — 2D boxes on another
pixel scale, boxes no camera can see, the nuScenes JSON meta, the evidence a stage used, the
lt3d-lf preset's origin, AV2's placeholders."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import error_lines


def _scaled(src, dst, factor: float):
    data = pq.read_table(src)
    for c in ("x1", "y1", "x2", "y2"):
        data = data.set_column(data.column_names.index(c), c,
                               pa.array((data.column(c).to_numpy() * factor).astype(np.float32)))
    pq.write_table(data, dst)
    return dst


@pytest.mark.parametrize("command", ["rescore", "latefuse", "calibrate"])
def test_2d_boxes_on_another_pixel_scale_are_refused(command, small_tables, tmp_path, run_cli):
    """A full-resolution 2D table against quarter-size cameras used to rescore every box down and
    leave the mAP where it was: refused, naming the camera and the sizes."""
    t = small_tables
    big = _scaled(t / "b2d.parquet", tmp_path / "b2d_x4.parquet", 4.0)
    args = {"rescore": ["rescore"], "latefuse": ["latefuse", "--preset", "lt3d-lf"],
            "calibrate": ["calibrate", "--gt", t / "gt"]}[command]
    out = tmp_path / ("c.json" if command == "calibrate" else "o.parquet")
    code, _, err = run_cli(*args, "--lidar", t / "lidar.parquet", "--boxes2d", big, "--cameras",
                           t / "gt" / "cameras.parquet", "-o", out)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "pixel scales" in lines[0] and "CAM_" in lines[0], err
    assert "x the image size" in lines[0] and not out.exists()
    # the boxes as they are pass the check
    code, _, err = run_cli(*args, "--lidar", t / "lidar.parquet", "--boxes2d", t / "b2d.parquet", "--cameras",
                           t / "gt" / "cameras.parquet", "-o", out, "-q")
    assert code == 0, err


def test_boxes_of_a_log_without_cameras_are_warned_about_and_counted(av2_root, tmp_path, run_cli):
    """On the real AV2 logs one log has no calibration: its boxes used to come out 'unchanged' and be
    evaluated beside rescored ones. Now: one warning line naming the log, and counted as
    no_camera, apart from unchanged."""
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.fusion import Evidence, Rescore
    from lt3d.tables.gt_dir import read_gt_dir

    code, _, err = run_cli("gt", "--av2-root", av2_root / "sensor", "--split", "val", "-o", tmp_path / "gt")
    assert code == 0, err
    gt = read_gt_dir(tmp_path / "gt")
    lidar = gt.gt.with_column("score", np.full(len(gt.gt), 0.5, np.float32))
    b2d = project_gt_2d(gt.gt, gt.cameras)
    b2d = b2d.with_column("score", np.full(len(b2d), 0.9, np.float32))
    pq_path = tmp_path / "lidar.parquet"
    from lt3d.tables.io import write_parquet

    write_parquet(lidar, pq_path)
    write_parquet(b2d, tmp_path / "b2d.parquet")
    code, out, err = run_cli("rescore", "--lidar", pq_path, "--boxes2d", tmp_path / "b2d.parquet", "--cameras",
                             tmp_path / "gt" / "cameras.parquet", "-o", tmp_path / "r.parquet")
    assert code == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    no_cam_log = "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"
    assert len(warnings) == 1 and no_cam_log in warnings[0] and "no camera rows" in warnings[0], err
    n_log = int(np.sum([t.startswith(no_cam_log) for t in lidar.col("sample_token")]))
    with pytest.warns(Warning, match="no camera rows"):
        result = Rescore()(lidar, Evidence(boxes2d=b2d, cameras=gt.cameras))
    totals = result.summaries[0].totals()
    assert totals["no_camera"] == n_log > 1000 and totals["up"] > 0
    assert sum(totals.values()) == len(lidar)


def test_nuscenes_json_meta_follows_the_provenance(small_tables, tmp_path, run_cli):
    """The meta block was hard-coded to use_lidar true, use_camera false, for FCOS3D exports and
    fused tables too."""
    from lt3d.convert.nuscenes_json import modality_meta

    assert modality_meta(({"tool": "detect", "detector": "fcos3d", "modality": "camera"},)) == {
        "use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    assert modality_meta(({"tool": "detect", "detector": "centerpoint"}, {"stage": "rescore"}))["use_camera"]
    assert modality_meta(({"tool": "detect", "detector": "centerpoint"},)) == {
        "use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}
    assert modality_meta(())["use_lidar"] and not modality_meta(())["use_camera"]
    t = small_tables
    code, _, err = run_cli("rescore", "--lidar", t / "lidar.parquet", "--boxes2d", t / "b2d.parquet", "--cameras",
                           t / "gt" / "cameras.parquet", "-o", tmp_path / "fused.json", "-q")
    assert code == 0, err
    assert json.loads((tmp_path / "fused.json").read_text())["meta"]["use_camera"] is True


def test_rescore_records_the_evidence_it_used(small_tables):
    from lt3d.fusion import Evidence, Rescore
    from lt3d.tables.gt_dir import read_gt_dir
    from lt3d.tables.io import read_parquet

    t = small_tables
    gt = read_gt_dir(t / "gt")
    lidar, rgb, b2d = (read_parquet(t / f"{n}.parquet") for n in ("lidar", "rgb", "b2d"))
    both = Rescore()(lidar, Evidence(rgb=rgb, boxes2d=b2d, cameras=gt.cameras)).table
    assert both.provenance[-1]["evidence_used"] == "boxes2d"
    rgb_only = Rescore()(lidar, Evidence(rgb=rgb, cameras=gt.cameras)).table
    assert rgb_only.provenance[-1]["evidence_used"].startswith("rgb")


def test_the_lt3d_lf_preset_says_where_its_factors_come_from(small_tables, tmp_path, run_cli):
    t = small_tables
    code, _, err = run_cli("latefuse", "--lidar", t / "lidar.parquet", "--boxes2d", t / "b2d.parquet", "--cameras",
                           t / "gt" / "cameras.parquet", "--preset", "lt3d-lf", "-o", tmp_path / "l.parquet", "-q")
    assert code == 0 and "tuned on real nuScenes val" in err, err


def test_av2_reports_no_nds_and_no_placeholder_errors(av2_root, tmp_path, run_cli):
    code, _, err = run_cli("gt", "--av2-root", av2_root / "sensor", "--split", "val", "-o", tmp_path / "gt")
    assert code == 0, err
    data = pq.read_table(tmp_path / "gt" / "gt.parquet")
    pq.write_table(data.append_column("score", pa.array(np.ones(data.num_rows, np.float32))), tmp_path / "p.parquet")
    code, out, err = run_cli("eval", "--gt", tmp_path / "gt", "--pred", tmp_path / "p.parquet", "-o", tmp_path / "r",
                             "--no-plots")
    assert code == 0, err
    rows = [line for line in out.splitlines() if line.startswith("│ REGULAR_VEHICLE")]
    assert rows and rows[0].count("n/a") == 2 and "1.000 │ 1.000" not in rows[0], out
    from lt3d.eval import evaluate
    from lt3d.tables.gt_dir import read_gt_dir
    from lt3d.tables.io import read_parquet

    gt = read_gt_dir(tmp_path / "gt")
    report = evaluate(gt.gt, read_parquet(tmp_path / "p.parquet"), "av2-lt3d", frames=gt.frames)
    assert "NDS" not in repr(report) and "mAP" in repr(report)

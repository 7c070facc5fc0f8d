"""AV2 region of interest from the CLI: `gt --av2-root` stores each log's drivable area, `eval`
prunes to the ROI by default on av2-lt3d, `--no-roi` turns it off. Parity with av2 itself is in
tests/test_eval_av2_parity.py.
"""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lt3d.eval.av2_roi import RoiRaster


def test_gt_stores_the_drivable_area_and_eval_prunes_to_the_roi(av2_root, tmp_path, run_cli):
    gt = tmp_path / "gt"
    code, _, err = run_cli("gt", "--av2-root", av2_root / "sensor", "--split", "val", "-o", gt)
    assert code == 0, err
    roi = pq.read_table(gt / "roi.parquet")
    assert roi.column_names == ["log_id", "polygon", "vertex", "x", "y"]
    assert len(set(roi.column("log_id").to_pylist())) == 2 and roi.num_rows > 100
    # the GT as its own detections (score 1): every box is found, in or out of the ROI
    table = pq.read_table(gt / "gt.parquet")
    pq.write_table(
        table.append_column("score", pa.array(np.ones(table.num_rows, np.float32))), tmp_path / "pred.parquet"
    )
    code, _, err = run_cli(
        "eval", "--gt", gt, "--pred", tmp_path / "pred.parquet", "-o", tmp_path / "r", "--no-plots", "-q"
    )
    assert code == 0, err
    pruned = json.loads((tmp_path / "r" / "metrics_summary.json").read_text())
    block = pruned["lt3d"]["roi"]
    assert block["applied"] and 0 < block["gt_kept"] < block["gt_total"] and block["logs_without_map"] == []
    code, _, err = run_cli(
        "eval", "--gt", gt, "--pred", tmp_path / "pred.parquet", "-o", tmp_path / "r2", "--no-plots", "-q", "--no-roi"
    )
    assert code == 0, err
    full = json.loads((tmp_path / "r2" / "metrics_summary.json").read_text())
    assert "roi" not in full["lt3d"]
    assert full["lt3d"]["counts"]["num_gt_evaluated"] > pruned["lt3d"]["counts"]["num_gt_evaluated"]
    # a damaged roi.parquet is one line before any work
    pq.write_table(roi.drop_columns(["vertex"]), gt / "roi.parquet")
    code, _, err = run_cli("eval", "--gt", gt, "--pred", tmp_path / "pred.parquet", "-o", tmp_path / "r3")
    assert code == 1 and "roi.parquet" in err and "vertex" in err and not (tmp_path / "r3").exists()


def test_roi_raster_by_hand():
    """A 1 m x 1 m drivable square at (10..11, 20..21): the grid starts at (10, 20), 0.1 m cells;
    the ROI reaches 5 m (50 cells) beyond the square and no further.
    """
    raster = RoiRaster.from_polygons([np.array([[10.0, 20.0], [11.0, 20.0], [11.0, 21.0], [10.0, 21.0]])])
    assert raster.array.shape == (20, 20) and list(raster.offset) == [-10.0, -20.0]
    assert raster.array.all()  # the grid (square + 1 m) lies within 5 m of the square
    assert raster.contains(np.array([[10.5, 20.5], [11.9, 21.9], [9.99, 20.5], [12.01, 20.5]])).tolist() == [
        True,
        True,
        True,
        False,
    ]  # 9.99 truncates to cell 0, as av2 truncates; 12.01 is off the grid

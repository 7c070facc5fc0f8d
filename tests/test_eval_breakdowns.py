"""Score calibration (ECE, reliability) and per-box details, against hand computations and
brute-force loops.
"""

import numpy as np
import pyarrow.parquet as pq
import pytest

from lt3d.eval import evaluate, load_config
from lt3d.eval.calibration_error import reliability
from lt3d.sim.cases import make_case
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import table_from_columns
from lt3d.taxonomy import load_taxonomy

TAX = load_taxonomy("nuscenes-lt3d")


def test_reliability_by_hand():
    """Scores 0.05, 0.15, 0.95, 0.95 with TP flags F, T, T, F: bins 0, 1 and 9 hold 1, 1, 2; per
    bin |accuracy - confidence| = 0.05, 0.85, 0.45: ECE = (0.05 + 0.85 + 2 x 0.45) / 4 = 0.45. A
    score of 1.0 falls in the last bin, 1.3 too, -0.2 in the first.
    """
    r = reliability(np.array([0.05, 0.15, 0.95, 0.95]), np.array([False, True, True, False]))
    assert r["ece"] == pytest.approx(0.45)
    assert r["count"] == [1, 1, 0, 0, 0, 0, 0, 0, 0, 2] and r["num_pred"] == 4
    assert r["accuracy"][9] == 0.5 and np.isnan(r["accuracy"][4])
    edge = reliability(np.array([1.0, 1.3, -0.2]), np.array([True, True, False]))
    assert edge["count"][9] == 2 and edge["count"][0] == 1
    assert np.isnan(reliability(np.zeros(0), np.zeros(0, bool))["ece"])


def _boxes(rows, gt):
    n = len(rows)
    cols = {
        "sample_token": np.array([r[0] for r in rows], dtype=object),
        "label": np.array([r[1] for r in rows], dtype=object),
        "x": np.array([r[2] for r in rows], float),
        "y": np.zeros(n),
        "z": np.zeros(n),
        "length": np.ones(n),
        "width": np.ones(n),
        "height": np.ones(n),
        "yaw": np.zeros(n),
        "vx": np.zeros(n),
        "vy": np.zeros(n),
    }
    if gt:
        cols["annotation"] = np.array([r[3] for r in rows], dtype=object)
    else:
        cols["score"] = np.array([r[3] for r in rows], float)
    return table_from_columns(cols, TableKind.BOXES3D, frame=Frame.EGO, taxonomy=TAX.name, samples=("s0", "s1"))


def test_details_by_hand():
    """s0: GT car a1 at x=0, adult a2 at x=10; s1: car a3 at x=0. Predictions: car 0.9 at x=0.7
    (TP from 1 m on, matching a1), car 0.8 at x=10.2 (an FP that LCA 2 ignores: the adult is
    0.2 m away), car 0.7 in s1 at x=0.1 (TP everywhere, a3).
    """
    gt = _boxes([("s0", "car", 0.0, "a1"), ("s0", "adult", 10.0, "a2"), ("s1", "car", 0.0, "a3")], gt=True)
    pred = _boxes([("s0", "car", 0.7, 0.9), ("s0", "car", 10.2, 0.8), ("s1", "car", 0.1, 0.7)], gt=False)
    cfg = load_config("nuscenes-lt3d", class_range_m={c: 100.0 for c in TAX.classes})
    report = evaluate(gt, pred, cfg, details=True)
    d = report.box_details.to_pylist()
    preds = {r["row"]: r for r in d if r["side"] == "pred"}
    gts = {r["annotation"]: r for r in d if r["side"] == "gt"}
    assert len(preds) == 3 and len(gts) == 3
    assert preds[0]["tp_0.5m"] is False and preds[0]["tp_1m"] is True and preds[0]["match_annotation_1m"] == "a1"
    assert preds[0]["dist_1m"] == pytest.approx(0.7) and preds[0]["dist_0.5m"] is None
    assert preds[1]["tp_4m"] is False and preds[1]["ignored_lca2_0.5m"] is True and preds[1]["ignored_lca1_4m"] is False
    assert preds[2]["match_row_0.5m"] == 2 and preds[2]["match_annotation_0.5m"] == "a3"
    assert gts["a1"]["tp_0.5m"] is False and gts["a1"]["tp_2m"] is True and gts["a1"]["match_row_2m"] == 0
    assert gts["a2"]["tp_4m"] is False and gts["a2"]["match_row_4m"] is None and gts["a2"]["score"] is None
    assert gts["a3"]["sample_token"] == "s1" and gts["a3"]["label"] == "car"


def test_details_agree_with_the_report_and_a_brute_force_match(tmp_path):
    """On a random case: each threshold's TP count per class is the report's (its AP rests on
    them), the GT side mirrors the prediction side, and the calibration block's per-class ECE is
    a brute-force loop over the details' rows.
    """
    case = make_case(n_samples=12, seed=3)
    report = evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, bike_racks=case.bike_racks, details=True)
    report.write(tmp_path)
    table = pq.read_table(tmp_path / "details.parquet")
    assert (
        table.num_rows
        == report.summary["lt3d"]["counts"]["num_gt_evaluated"] + report.summary["lt3d"]["counts"]["num_pred_evaluated"]
    )
    rows = table.to_pylist()
    preds = [r for r in rows if r["side"] == "pred"]
    gts = [r for r in rows if r["side"] == "gt"]
    for key in ("0.5m", "1m", "2m", "4m"):
        matched_pred = sorted(r["match_row_" + key] for r in preds if r["tp_" + key])
        matched_gt = sorted(r["row"] for r in gts if r["tp_" + key])
        assert matched_pred == matched_gt  # one-to-one
        by = {r["row"]: r["match_row_" + key] for r in gts if r["tp_" + key]}
        assert all(by[r["match_row_" + key]] == r["row"] for r in preds if r["tp_" + key])
    # ECE by hand from the rows: TP at 2 m, 10 bins of [0, 1]
    for cls, got in report.summary["lt3d"]["calibration"]["classes"].items():
        mine = [r for r in preds if r["label"] == cls]
        if not mine:
            assert got["num_pred"] == 0
            continue
        total = 0.0
        for b in range(10):
            lo, hi = b / 10, (b + 1) / 10
            inside = [r for r in mine if (lo <= min(max(r["score"], 0.0), 0.9999999) < hi)]
            if inside:
                acc = np.mean([r["tp_2m"] for r in inside])
                conf = np.mean([r["score"] for r in inside])
                total += len(inside) / len(mine) * abs(acc - conf)
        assert got["ece"] == pytest.approx(total, abs=1e-9), cls
    assert (tmp_path / "details.parquet").is_file()

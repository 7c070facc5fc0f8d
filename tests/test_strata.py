"""Strata: lidar-point sparse/dense and distance bins under the ignore rule, against a hand case
and an independent brute force of the rule (a pure-Python matcher and AP written here).
"""

import numpy as np
import pytest

from lt3d.errors import LT3DError
from lt3d.eval import evaluate, load_config
from lt3d.eval.inputs import prepare_inputs
from lt3d.sim.cases import make_case
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import table_from_columns
from lt3d.taxonomy import load_taxonomy

TAX = load_taxonomy("nuscenes-lt3d")


def _boxes(rows, gt):
    n = len(rows)
    cols = {
        "sample_token": np.array(["s0"] * n, dtype=object),
        "label": np.array([r[0] for r in rows], dtype=object),
        "x": np.array([r[1] for r in rows], float),
        "y": np.zeros(n),
        "z": np.zeros(n),
        "length": np.ones(n),
        "width": np.ones(n),
        "height": np.ones(n),
        "yaw": np.zeros(n),
        "vx": np.zeros(n),
        "vy": np.zeros(n),
    }
    cols["num_lidar_pts" if gt else "score"] = np.array([r[2] for r in rows], np.int32 if gt else float)
    return table_from_columns(cols, TableKind.BOXES3D, frame=Frame.EGO, taxonomy=TAX.name, samples=("s0",))


def test_hand_case_sparse_and_dense():
    """Two adults, A (100 points) at x=0 and B (2 points) at x=10: the median 51 makes A dense and
    B sparse. Detections: A (0.9), B (0.8), a false positive at x=30 (0.7). In the sparse stratum
    the detection of A is near a GT of the other stratum, so it is neither TP nor FP; the ranking
    is B (TP) then the FP: precision 1 up to recall 1, and 1/2 at recall 1 exactly (np.interp
    takes the last point there). The devkit's AP averages recall points 1..100 (min_recall 0 drops
    point 0): AP = (99 + 0.5) / 100 at every threshold; the same for dense.
    """
    gt = _boxes([("adult", 0.0, 100), ("adult", 10.0, 2)], gt=True)
    pred = _boxes([("adult", 0.1, 0.9), ("adult", 10.1, 0.8), ("adult", 30.0, 0.7)], gt=False)
    cfg = load_config("nuscenes-lt3d", class_range_m={c: 100.0 for c in TAX.classes})
    report = evaluate(gt, pred, cfg, strata="lidar-points")
    block = report.summary["lt3d"]["strata"]["lidar-points"]
    assert block["median_points"]["adult"] == 51.0 and block["rule"] == "ignore"
    for name in ("sparse", "dense"):
        assert block["strata"][name]["classes"]["adult"] == pytest.approx(99.5 / 100, abs=1e-12), name
        assert block["strata"][name]["num_gt"]["adult"] == 1
    # without the ignore rule the other stratum's detection is a false positive ranked first
    plain = evaluate(gt.filter(np.array([False, True])), pred, cfg)
    assert plain.summary["mean_dist_aps"]["adult"] < 0.9


def _brute_force_stratum(inputs, cfg, selected):
    """(class -> AP at LCA 0, mean over thresholds) under the ignore rule, the slow way."""
    gt, pred = inputs.gt, inputs.pred
    out = {}
    for c, name in enumerate(cfg.class_names):
        pos = [i for i in range(len(gt)) if gt.label[i] == c and selected[i]]
        ign = [i for i in range(len(gt)) if gt.label[i] == c and not selected[i]]
        rows = sorted((i for i in range(len(pred)) if pred.label[i] == c), key=lambda i: -pred.score[i])
        aps = []
        for th in cfg.dist_ths_m:
            taken, flags = set(), []
            for p in rows:
                best, best_d = None, np.inf
                for g in pos:
                    if gt.sample[g] != pred.sample[p] or g in taken:
                        continue
                    d = float(np.hypot(*(gt.xyz[g, :2] - pred.xyz[p, :2])))
                    if d < best_d:
                        best, best_d = g, d
                if best is not None and best_d < th:
                    taken.add(best)
                    flags.append(True)
                elif any(
                    gt.sample[g] == pred.sample[p] and np.hypot(*(gt.xyz[g, :2] - pred.xyz[p, :2])) < th for g in ign
                ):
                    continue
                else:
                    flags.append(False)
            npos = len(pos)
            if npos == 0 or not any(flags):
                aps.append(0.0)
                continue
            tp = np.cumsum(flags)
            fp = np.cumsum(~np.array(flags))
            prec = np.interp(np.linspace(0, 1, 101), tp / npos, tp / (tp + fp), right=0)
            first = round(100 * cfg.min_recall) + 1
            aps.append(float(np.mean(np.clip(prec[first:] - cfg.min_precision, 0, None))) / (1 - cfg.min_precision))
        out[name] = float(np.mean(aps))
    return out


@pytest.mark.parametrize("protocol", ["nuscenes-lt3d", "nuscenes"])
def test_ignore_rule_equals_a_brute_force(protocol):
    case = make_case(n_samples=10, gt_per_sample=14, preds_per_sample=50, seed=9, tie_fraction=0.0, taxonomy=protocol)
    rng = np.random.default_rng(0)
    gt = case.gt.with_column("num_lidar_pts", rng.integers(1, 300, len(case.gt)).astype(np.int32))
    report = evaluate(
        gt,
        case.pred,
        protocol,
        frames=case.frames,
        bike_racks=case.bike_racks,
        strata="lidar-points",
        strata_rule="ignore",
        ranges_m=(0, 20, 40),
    )
    cfg = report.config
    inputs = prepare_inputs(gt, case.pred, cfg, case.frames, case.bike_racks)
    points = np.asarray(gt.col("num_lidar_pts"), float)[inputs.gt.row]
    medians = {c: np.median(points[inputs.gt.label == c]) for c in np.unique(inputs.gt.label)}
    sparse = np.array([points[i] <= medians[inputs.gt.label[i]] for i in range(len(points))], dtype=bool)
    block = report.summary["lt3d"]["strata"]["lidar-points"]["strata"]
    checked = 0
    for name, selected in (("sparse", sparse), ("dense", ~sparse)):
        expected = _brute_force_stratum(inputs, cfg, selected)
        for cls, ap in expected.items():
            assert block[name]["classes"][cls] == pytest.approx(ap, abs=1e-12), (name, cls)
            checked += ap > 0
    assert checked >= 6
    # the distance bins under the ignore rule: GT in the bin are the positives, predictions uncut
    for lo, hi in ((0, 20), (20, 40)):
        selected = (inputs.gt.ego_dist >= lo) & (inputs.gt.ego_dist < hi)
        expected = _brute_force_stratum(inputs, cfg, selected)
        for cls, ap in expected.items():
            assert report.summary["lt3d"]["per_range"][f"{lo}-{hi}"][cls] == pytest.approx(ap, abs=1e-12)
    assert report.summary["lt3d"]["per_range_rule"] == "ignore"


def test_strata_refusals():
    case = make_case(n_samples=3, seed=1)
    with pytest.raises(LT3DError, match="strata"):
        evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, strata="points")
    with pytest.raises(LT3DError, match="no LiDAR point count"):
        evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, strata="lidar-points", strata_rule="restrict")
    with pytest.raises(LT3DError, match="strata_rule"):
        evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, strata_rule="drop")
    no_points = case.gt.data.drop_columns(["num_lidar_pts"])
    from dataclasses import replace

    with pytest.raises(LT3DError, match="num_lidar_pts"):
        evaluate(
            replace(case.gt, data=no_points), case.pred, "nuscenes-lt3d", frames=case.frames, strata="lidar-points"
        )

"""Evaluator behaviour: the LCA test vector, hierarchical rules against a brute-force reference,
identity/empty cases, groups, confusion, range bins, and every bad-input case.
"""

import json
import re

import numpy as np
import pytest
from helpers import matching_backend
from hypothesis import given
from hypothesis import strategies as st

from lt3d.errors import LT3DError
from lt3d.eval import evaluate, load_config
from lt3d.sim.cases import make_case
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import table_from_columns
from lt3d.taxonomy import load_taxonomy


def boxes(rows, sample="s0", gt=False, frame=Frame.EGO, taxonomy="nuscenes-lt3d", samples=None):
    """rows: (label, x, y[, score])."""
    n = len(rows)
    cols = {
        "sample_token": np.array([r[4] if len(r) > 4 else sample for r in rows] if n else [], dtype=object),
        "label": np.array([r[0] for r in rows], dtype=object),
        "x": np.array([r[1] for r in rows], dtype=float),
        "y": np.array([r[2] for r in rows], dtype=float),
        "z": np.zeros(n),
        "length": np.ones(n),
        "width": np.ones(n),
        "height": np.ones(n),
        "yaw": np.zeros(n),
        "vx": np.zeros(n),
        "vy": np.zeros(n),
    }
    if not gt:
        cols["score"] = np.array([r[3] if len(r) > 3 else 0.5 for r in rows], dtype=float)
    return table_from_columns(cols, TableKind.BOXES3D, frame=frame, taxonomy=taxonomy, samples=samples or (sample,))


def test_lca_test_vector_from_protocol():
    """protocol.md §3: GT child (0,0), adult (20,0), car (40,0); 4 child predictions; d = 1 m."""
    gt = boxes([("child", 0, 0), ("adult", 20, 0), ("car", 40, 0)], gt=True)
    pred = boxes([("child", 0.1, 0, 0.9), ("child", 20.1, 0, 0.8), ("child", 40.1, 0, 0.7), ("child", 60, 0, 0.6)])
    cfg = load_config("nuscenes-lt3d", class_range_m={c: 100.0 for c in load_taxonomy("nuscenes-lt3d").classes})
    report = evaluate(gt, pred, cfg)
    child = {lvl: report.summary["lt3d"]["lca_aps"][lvl]["child"]["1.0"] for lvl in ("0", "1", "2")}
    assert child["0"] == pytest.approx(0.9925, abs=1e-12)
    assert child["1"] == pytest.approx(0.99333, abs=1e-5)
    assert child["2"] == pytest.approx(0.995, abs=1e-12)
    assert report.summary["label_aps"]["child"]["1.0"] == child["0"]


# protocol.md §1's superclasses of the labels the brute force uses (transcribed, not lt3d's taxonomy).
SUPERCLASS = {
    "adult": "pedestrian",
    "child": "pedestrian",
    "police_officer": "pedestrian",
    "stroller": "pedestrian",
    "car": "vehicle",
    "debris": "movable",
}


def protocol_lca(a, b):
    return 0 if a == b else 1 if SUPERCLASS[a] == SUPERCLASS[b] else 2


def brute_force_hier_ap(gt_rows, pred_rows, cls, d, level):
    """protocol.md §3's pseudo-code and §2.4's AP, written from the text alone (one sample, BEV,
    LT3D config: min_recall = min_precision = 0). Ties in score: higher original index first.
    """
    gts = [(lab, np.array([x, y])) for lab, x, y in gt_rows]
    npos = sum(1 for lab, _ in gts if lab == cls)
    order = sorted([(s, i) for i, (lab, _, _, s) in enumerate(pred_rows) if lab == cls], reverse=True)
    taken, flags = set(), []
    for _, i in order:
        p = np.array(pred_rows[i][1:3])
        best, m = None, np.inf
        for j, (lab, g) in enumerate(gts):
            dist = np.linalg.norm(g - p)
            if lab == cls and j not in taken and dist < m:
                best, m = j, dist
        if m < d:
            taken.add(best)
            flags.append(True)
            continue
        if level >= 1:
            sibling = [
                np.linalg.norm(g - p)
                for j, (lab, g) in enumerate(gts)
                if lab != cls and j not in taken and protocol_lca(lab, cls) <= level
            ]
            if sibling and min(sibling) < d:
                continue  # ignored: neither TP nor FP
        flags.append(False)
    if npos == 0 or not any(flags):
        return 0.0
    tp = np.cumsum(flags)
    fp = np.cumsum(np.logical_not(flags))
    prec, rec = tp / (tp + fp), tp / npos
    prec_at = np.interp(np.linspace(0, 1, 101), rec, prec, right=0)
    return float(np.mean(np.maximum(prec_at[1:], 0.0)))


LABELS = tuple(SUPERCLASS)


@given(
    st.lists(st.tuples(st.sampled_from(LABELS), st.integers(0, 12), st.integers(0, 3)), min_size=1, max_size=10),
    st.lists(
        st.tuples(st.sampled_from(LABELS), st.integers(0, 12), st.integers(0, 3), st.integers(1, 6)),
        min_size=1,
        max_size=14,
    ),
)
def test_hierarchical_ap_equals_brute_force(gt_rows, pred_rows):
    """Scores drawn from 6 values, so most cases have tied scores (the tie rule is exercised)."""
    tax = load_taxonomy("nuscenes-lt3d")
    gt_rows = [(lab, x * 0.5, y * 0.5) for lab, x, y in gt_rows]
    pred_rows = [(lab, x * 0.5 + 0.1, y * 0.5, s / 10) for lab, x, y, s in pred_rows]
    cfg = load_config("nuscenes-lt3d", class_range_m={c: 100.0 for c in tax.classes})
    for backend in ("numpy", "numba"):
        with matching_backend(backend):
            report = evaluate(boxes(gt_rows, gt=True), boxes(pred_rows), cfg).summary["lt3d"]["lca_aps"]
        for cls in set(lab for lab, *_ in pred_rows):
            for d in (0.5, 1.0, 2.0):
                for level in (0, 1, 2):
                    expected = brute_force_hier_ap(gt_rows, pred_rows, cls, d, level)
                    assert report[str(level)][cls][str(d)] == pytest.approx(expected, abs=1e-12), (
                        backend,
                        cls,
                        d,
                        level,
                    )


@pytest.mark.parametrize("seed", [0, 1])
def test_both_matchers_agree_on_groups_cross_class_rules_and_distance_ties(seed):
    """The numpy and numba matchers on the rules the evaluator, the confusion matrices and the
    late-fusion calibration use (own class; superclass with one taken-group per class; an
    arbitrary allowed matrix with random groups), on a case whose GT sit on a 1 m grid so that
    many candidate distances tie.
    """
    from dataclasses import replace

    from lt3d.eval.inputs import prepare_inputs
    from lt3d.eval.matching import greedy_match, nearest_other_class
    from lt3d.sim.cases import make_case

    case = make_case(
        n_samples=30, gt_per_sample=30, preds_per_sample=120, taxonomy="nuscenes-lt3d", seed=seed, tie_fraction=0.2
    )
    cfg = load_config("nuscenes-lt3d")
    inputs = prepare_inputs(case.gt, case.pred, cfg, case.frames, case.bike_racks)
    gt = replace(inputs.gt, xyz=np.round(inputs.gt.xyz))
    pred = replace(inputs.pred, xyz=np.round(inputs.pred.xyz * 2) / 2)
    tax, rng = cfg.taxonomy, np.random.default_rng(seed)
    n = len(tax.classes)
    parent = np.array([tax.coarse_classes.index(tax.parent[c]) for c in tax.classes])
    rules = [
        (np.eye(n, dtype=bool), None),
        (parent[:, None] == parent[None, :], pred.label),
        (rng.random((n, n)) < 0.3, rng.integers(0, 3, len(pred))),
    ]
    thresholds = np.array([0.5, 1.0, 2.0, 4.0])
    for allowed, group in rules:
        results = {}
        for backend in ("numpy", "numba"):
            with matching_backend(backend):
                results[backend] = (
                    *greedy_match(pred, gt, len(inputs.sample_tokens), allowed, thresholds, False, group),
                    nearest_other_class(pred, gt, len(inputs.sample_tokens), tax.lca_matrix, True),
                )
        for a, b in zip(results["numpy"], results["numba"]):
            np.testing.assert_array_equal(a, b)
        assert (results["numpy"][0] >= 0).sum() > 100  # matches were made


def test_identity_gives_perfect_ap_and_empty_predictions_give_zero_report():
    case = make_case(n_samples=10, taxonomy="nuscenes-lt3d", seed=3)
    gt = case.gt.filter(case.gt.col("num_lidar_pts") + case.gt.col("num_radar_pts") > 0)  # points-filter-proof
    gt_as_pred = gt.with_column("score", np.linspace(1, 0.1, len(gt)))
    report = evaluate(gt, gt_as_pred, "nuscenes-lt3d", frames=case.frames)
    present = [c for c, n in report.summary["lt3d"]["num_gt"].items() if n > 0]
    assert all(report.summary["mean_dist_aps"][c] == pytest.approx(1.0) for c in present)
    assert report.summary["label_tp_errors"][present[0]]["trans_err"] == pytest.approx(0.0)
    empty = gt_as_pred.filter(np.zeros(len(gt_as_pred), bool))
    zero = evaluate(gt, empty, "nuscenes-lt3d", frames=case.frames)
    assert zero.summary["mean_ap"] == 0.0
    assert all(v == 0.0 for g in zero.summary["lt3d"]["groups_ap0"].values() for v in g.values())
    # Groups average the classes with GT; a group whose classes have none in this split is n/a.
    for group, g in zero.summary["lt3d"]["groups"].items():
        averaged = zero.summary["lt3d"]["group_classes"][group]["averaged"]
        assert all((v == 0.0) if averaged else np.isnan(v) for v in g.values()), (group, g)
    assert zero.summary["tp_errors"]["trans_err"] == 1.0


def test_headline_is_lca0_and_groups_are_means_over_classes_with_gt():
    case = make_case(n_samples=30, taxonomy="nuscenes-lt3d", seed=5)
    s = evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames).summary
    tax = load_taxonomy("nuscenes-lt3d")
    assert s["mean_ap"] == s["lt3d"]["mean_ap_lca"]["0"]
    num_gt = s["lt3d"]["num_gt"]
    for group, members in tax.groups.items():
        with_gt = [c for c in members if num_gt[c] > 0]
        assert s["lt3d"]["group_classes"][group] == {"averaged": len(with_gt), "classes": len(members)}
        assert s["lt3d"]["groups"][group]["0"] == pytest.approx(np.mean([s["mean_dist_aps"][c] for c in with_gt]))
        lca1 = np.mean([np.mean(list(s["lt3d"]["lca_aps"]["1"][c].values())) for c in with_gt])
        assert s["lt3d"]["groups"][group]["1"] == pytest.approx(lca1)
        # The devkit's rule, beside: every class, AP 0 without GT.
        assert s["lt3d"]["groups_ap0"][group]["0"] == pytest.approx(np.mean([s["mean_dist_aps"][c] for c in members]))
    assert s["lt3d"]["groups_ap0"]["All"]["0"] == pytest.approx(s["mean_ap"])


def test_a_class_without_gt_is_na_in_the_group_means_but_ap_0_in_map():
    """Few = {child, stroller}; the split has no stroller. Few is child's AP alone (1/1 averaged),
    while mAP keeps the devkit's rule. A group none of whose classes has GT is n/a (NaN).
    """
    spec = {
        "name": "mini4",
        "classes": ["car", "adult", "child", "stroller"],
        "hierarchy": {"vehicle": ["car"], "pedestrian": ["adult", "child"], "movable": ["stroller"]},
        "class_range_m": {"car": 50, "adult": 40, "child": 40, "stroller": 40},
        "groups": {"Many": ["car", "adult"], "Few": ["child", "stroller"]},
    }
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = f"{tmp}/tax.json"
        with open(path, "w") as fh:
            json.dump(spec, fh)
        cfg = load_config("nuscenes-lt3d", taxonomy=path)
        gt = boxes([("car", 0, 0), ("child", 5, 0), ("adult", 10, 0)], gt=True, taxonomy="mini4")
        pred = boxes([("car", 0.2, 0, 0.9), ("child", 5.1, 0, 0.7), ("stroller", 20, 0, 0.6)], taxonomy="mini4")
        s = evaluate(gt, pred, cfg).summary
        # Hand computation: car, child found exactly (AP 1); adult missed (0); stroller no GT.
        aps = s["mean_dist_aps"]
        assert aps["car"] == pytest.approx(1.0) and aps["child"] == pytest.approx(1.0) and aps["adult"] == 0.0
        assert aps["stroller"] == 0.0 and s["lt3d"]["num_gt"]["stroller"] == 0
        lt = s["lt3d"]
        assert lt["groups"]["Few"]["0"] == pytest.approx(1.0) and lt["group_classes"]["Few"]["averaged"] == 1
        assert lt["groups_ap0"]["Few"]["0"] == pytest.approx(0.5)
        assert lt["groups"]["All"]["0"] == pytest.approx(2 / 3) and s["mean_ap"] == pytest.approx(0.5)
        none = evaluate(gt.filter(gt.col("label") != "child"), pred, cfg).summary["lt3d"]
        assert np.isnan(none["groups"]["Few"]["0"]) and none["group_classes"]["Few"]["averaged"] == 0


def test_confusion_rows_sum_to_one_and_count_siblings():
    gt = boxes([("adult", 0, 0), ("child", 10, 0), ("car", 20, 0)], gt=True)
    pred = boxes([("adult", 0.1, 0, 0.9), ("adult", 10.1, 0, 0.8), ("adult", 20.1, 0, 0.7), ("child", 10, 0.2, 0.6)])
    cfg = load_config("nuscenes-lt3d", class_range_m={c: 100.0 for c in load_taxonomy("nuscenes-lt3d").classes})
    conf = evaluate(gt, pred, cfg).summary["lt3d"]["confusion"]["pedestrian"]
    i_adult, i_child = conf["classes"].index("adult"), conf["classes"].index("child")
    assert conf["matrix"][i_adult][i_adult] == pytest.approx(0.5)  # adult preds: one on adult, one on child
    assert conf["matrix"][i_adult][i_child] == pytest.approx(0.5)  # (the car-adjacent one is ignored)
    assert conf["matrix"][i_child][i_child] == pytest.approx(1.0)
    assert np.isnan(conf["matrix"][conf["classes"].index("stroller")][0])


def test_range_bins_filter_both_sides():
    gt = boxes([("car", 5, 0), ("car", 25, 0)], gt=True)
    pred = boxes([("car", 5.1, 0, 0.9), ("car", 35, 0, 0.8)])
    s = evaluate(gt, pred, "nuscenes-lt3d", ranges_m=(0, 20, 40)).summary["lt3d"]
    assert s["per_range"]["0-20"]["car"] == pytest.approx(1.0)
    assert s["per_range"]["20-40"]["car"] == 0.0


def test_range_cut_is_strict_and_zero_point_gt_dropped():
    gt = boxes([("debris", 29.999, 0), ("debris", 30.0, 5)], gt=True)
    gt = gt.with_column("num_lidar_pts", np.array([1, 1], np.int32))
    pred = boxes([("debris", 30.0, 0.0, 0.9)])  # exactly at 30 m: outside the 30 m debris range
    s = evaluate(gt, pred, "nuscenes-lt3d").summary
    assert s["lt3d"]["num_gt"]["debris"] == 1 and s["lt3d"]["num_pred"]["debris"] == 0
    gt0 = gt.with_column("num_lidar_pts", np.array([0, 0], np.int32))
    assert evaluate(gt0, pred, "nuscenes-lt3d").summary["lt3d"]["num_gt"]["debris"] == 0


def test_missing_and_extra_samples():
    gt = boxes([("car", 0, 0, 0, "a"), ("car", 0, 0, 0, "b")], gt=True, samples=("a", "b"))
    pred = boxes([("car", 0, 0, 0.5, "a")], samples=("a",))
    with pytest.raises(LT3DError, match=r"1 GT sample\(s\) are missing from the predictions: b"):
        evaluate(gt, pred)
    assert evaluate(gt, pred, allow_missing_samples=True).summary["label_aps"]["car"]["2.0"] == pytest.approx(0.5)
    extra = boxes([("car", 0, 0, 0.5, "a"), ("car", 0, 0, 0.5, "zzz")], samples=("a", "b", "zzz"))
    with pytest.raises(LT3DError, match="not in the ground truth: zzz"):
        evaluate(gt, extra)


def test_too_many_boxes_error_and_truncate():
    gt = boxes([("car", 0, 0)], gt=True)
    pred = boxes([("car", float(i), 0, i / 1000) for i in range(501)])
    with pytest.raises(LT3DError, match=r"more than 500 predicted boxes: s0 \(501 boxes\)"):
        evaluate(gt, pred)
    report = evaluate(gt, pred, max_boxes_policy="truncate")  # drops the lowest score, the one at x=0
    # Kept: x = 1..500 m; of those, x = 1..49 lie inside car's 50 m range (strict).
    assert report.summary["lt3d"]["counts"]["num_pred_evaluated"] == 49
    assert report.summary["label_aps"]["car"]["0.5"] == 0.0
    assert report.summary["label_aps"]["car"]["1.0"] == 0.0  # the nearest kept box is 1 m away (strict <)
    assert report.summary["label_aps"]["car"]["2.0"] > 0.0


def test_unknown_label_and_nan_are_errors():
    gt = boxes([("car", 0, 0)], gt=True)
    with pytest.raises(
        LT3DError, match="labels not in protocol 'nuscenes-lt3d' .pedestrian.; fix: `protocol='nuscenes'`"
    ):
        evaluate(gt, boxes([("pedestrian", 0, 0, 0.5)], taxonomy="nuscenes"), "nuscenes-lt3d")
    with pytest.raises(LT3DError, match="'x' has NaN/inf"):
        evaluate(gt, boxes([("car", float("nan"), 0, 0.5)]))


def test_unknown_protocol_and_bad_ranges():
    gt = boxes([("car", 0, 0)], gt=True)
    with pytest.raises(LT3DError, match="unknown protocol"):
        evaluate(gt, boxes([]), "kitti")
    with pytest.raises(LT3DError, match="ascending"):
        evaluate(gt, boxes([]), ranges_m=(20, 10))


@pytest.mark.slow
def test_eval_cli_bad_input_writes_nothing(tmp_path, run_cli):
    from lt3d.tables import write_parquet
    from lt3d.tables.gt_dir import GTDir, write_gt_dir

    case = make_case(n_samples=6, seed=8)
    write_gt_dir(tmp_path / "gt", GTDir(case.gt, case.frames, None, case.bike_racks))
    tokens = case.frames.col("sample_token")
    partial = case.pred.filter(case.pred.col("sample_token") != tokens[0])
    from dataclasses import replace

    write_parquet(replace(partial, samples=tuple(tokens[1:])), tmp_path / "partial.parquet")
    code, _, err = run_cli(
        "eval", "--gt", tmp_path / "gt", "--pred", tmp_path / "partial.parquet", "-o", tmp_path / "out", "-q"
    )
    assert code == 1 and f"missing from the predictions: {tokens[0]}" in err
    assert not (tmp_path / "out").exists()
    code, out, err = run_cli(
        "eval",
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "partial.parquet",
        "-o",
        tmp_path / "out",
        "--allow-missing-samples",
        "--ranges",
        "0,20,40",
    )
    assert code == 0, err
    names = {p.name for p in (tmp_path / "out" / "plots").iterdir()}
    # The default figures are the summary set; --plots all adds each class's PR and TP curves.
    assert {"ap_by_class.png", "ap_vs_distance.png", "confusion_pedestrian.png"} <= names
    assert "car_pr.png" not in names
    code, out_all, err = run_cli(
        "eval",
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "partial.parquet",
        "-o",
        tmp_path / "all",
        "--allow-missing-samples",
        "--plots",
        "all",
        "--plot-format",
        "svg",
        "-q",
    )
    assert code == 0, err
    assert {"car_pr.svg", "car_tp.svg", "ap_by_class.svg"} <= {p.name for p in (tmp_path / "all" / "plots").iterdir()}
    summary = json.loads((tmp_path / "out" / "metrics_summary.json").read_text())
    assert set(summary) >= {
        "label_aps",
        "mean_dist_aps",
        "mean_ap",
        "label_tp_errors",
        "tp_errors",
        "tp_scores",
        "nd_score",
        "cfg",
        "lt3d",
    }
    assert "group mAP" in out and "mAP (LCA=0)" in out
    # The devkit's console block, in its format (NuScenesEval.main's prints), from the same summary.
    lines = out.splitlines()
    assert f"mAP: {summary['mean_ap']:.4f}" in lines and f"NDS: {summary['nd_score']:.4f}" in lines
    assert f"mATE: {summary['tp_errors']['trans_err']:.4f}" in lines
    # The per-class table is printed once (the rich table; the devkit's TSV repeated it).
    assert "Object Class\tAP\tATE\tASE\tAOE\tAVE\tAAE" not in lines
    car = summary["label_tp_errors"]["car"]
    row = next(line for line in lines if line.startswith("│ car "))
    assert f"{summary['mean_dist_aps']['car']:.3f}" in row and f"{car['trans_err']:.3f}" in row
    assert f"{car['scale_err']:.3f}" in row


def test_custom_taxonomy_and_config_files(tmp_path):
    spec = {
        "name": "mini3",
        "classes": ["car", "adult", "child"],
        "hierarchy": {"vehicle": ["car"], "pedestrian": ["adult", "child"]},
        "class_range_m": {"car": 50, "adult": 40, "child": 40},
        "groups": {"Many": ["car", "adult"], "Few": ["child"]},
    }
    (tmp_path / "tax.json").write_text(json.dumps(spec))
    (tmp_path / "cfg.json").write_text(json.dumps({"dist_ths_m": [1.0, 2.0], "min_recall": 0.0, "min_precision": 0.0}))
    cfg = load_config("nuscenes-lt3d", tmp_path / "cfg.json", taxonomy=str(tmp_path / "tax.json"))
    gt = boxes([("car", 0, 0), ("child", 5, 0), ("adult", 10, 0)], gt=True, taxonomy="mini3")
    pred = boxes([("car", 0.2, 0, 0.9), ("adult", 5.1, 0, 0.8), ("child", 5.1, 0, 0.7)], taxonomy="mini3")
    s = evaluate(gt, pred, cfg).summary
    assert set(s["label_aps"]["car"]) == {"1.0", "2.0"}
    assert s["lt3d"]["groups"]["Few"]["0"] == pytest.approx(1.0)
    # The adult prediction sits on the child GT: an FP at LCA 0, ignored at LCA 1.
    assert s["lt3d"]["lca_aps"]["0"]["adult"]["1.0"] == pytest.approx(0.0)
    assert s["lt3d"]["lca_aps"]["1"]["adult"]["1.0"] == 0.0  # no TP at all: AP 0 at every level
    with pytest.raises(LT3DError, match="unknown config keys: bogus"):
        (tmp_path / "bad.json").write_text(json.dumps({"bogus": 1}))
        load_config("nuscenes-lt3d", tmp_path / "bad.json")


def test_config_files_in_the_devkits_key_names_read_back(tmp_path):
    """``--config`` takes the nuScenes devkit's key names (``dist_ths``, ``dist_th_tp``,
    ``class_range``, ``dist_fcn``), so the "cfg" a report writes reads back as the same config;
    hand-written expectations for the renamed fields.
    """
    (tmp_path / "devkit.json").write_text(
        json.dumps(
            {"dist_ths": [1.0, 3.0], "dist_th_tp": 3.0, "dist_fcn": "center_distance_3d", "class_range": {"car": 30}}
        )
    )
    cfg = load_config("nuscenes-lt3d", tmp_path / "devkit.json")
    assert cfg.dist_ths_m == (1.0, 3.0) and cfg.dist_th_tp_m == 3.0 and cfg.distance == "3d"
    assert cfg.class_range_m["car"] == 30 and cfg.class_range_m["adult"] == 40
    (tmp_path / "written.json").write_text(json.dumps(cfg.serialize()))
    assert load_config("nuscenes-lt3d", tmp_path / "written.json") == cfg


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"dist_ths": []}, "dist_ths_m needs at least one threshold"),
        ({"dist_ths_m": [0.5, float("nan")]}, "every dist_ths_m threshold must be a finite number > 0"),
        ({"dist_ths": [0.5, "x"]}, "every dist_ths_m threshold must be a finite number > 0, got 'x'"),
        ({"dist_th_tp": -1}, "dist_th_tp_m must be a finite number > 0, got -1"),
        ({"max_boxes_per_sample": 0}, "max_boxes_per_sample must be an integer >= 1 or null, got 0"),
        ({"mean_ap_weight": -2}, "mean_ap_weight must be a finite number >= 0"),
        ({"dist_fcn": "iou"}, "dist_fcn must be one of center_distance, center_distance_3d"),
        ({"dist_ths": [1.0], "dist_ths_m": [2.0]}, "both 'dist_ths' and 'dist_ths_m' are given"),
    ],
)
def test_config_file_values_are_checked(spec, message, tmp_path):
    (tmp_path / "cfg.json").write_text(json.dumps(spec))
    with pytest.raises(LT3DError, match=re.escape(message)):
        load_config("nuscenes-lt3d", tmp_path / "cfg.json")


@pytest.mark.parametrize(
    "ranges, message",
    [
        ((10.0, float("nan")), "at least two ascending edges"),
        ((-5.0, 10.0), "edges are distances in metres"),
        ((0.0, float("inf"), float("inf")), "at least two ascending edges"),
    ],
)
def test_distance_bins_are_checked_before_any_work(ranges, message):
    gt = boxes([("car", 0, 0)], gt=True)
    pred = boxes([("car", 0.1, 0, 0.9)])
    with pytest.raises(LT3DError, match=message):
        evaluate(gt, pred, load_config("nuscenes-lt3d"), ranges_m=ranges)


def test_eval_cli_reads_nuscenes_json_predictions(tmp_path, run_cli):
    from lt3d.tables import write_parquet
    from lt3d.tables.gt_dir import GTDir, write_gt_dir

    case = make_case(n_samples=8, seed=9)
    write_gt_dir(tmp_path / "gt", GTDir(case.gt, case.frames, None, case.bike_racks))
    write_parquet(case.pred, tmp_path / "pred.parquet")
    code, _, err = run_cli("convert", tmp_path / "pred.parquet", "-o", tmp_path / "pred.json")
    assert code == 0, err
    results = {}
    for name in ("pred.parquet", "pred.json"):
        code, _, err = run_cli(
            "eval", "--gt", tmp_path / "gt", "--pred", tmp_path / name, "-o", tmp_path / name[-4:], "--no-plots", "-q"
        )
        assert code == 0, err
        results[name] = json.loads((tmp_path / name[-4:] / "metrics_summary.json").read_text())
    assert results["pred.json"]["mean_ap"] == pytest.approx(results["pred.parquet"]["mean_ap"], abs=1e-9)
    assert results["pred.json"]["nd_score"] == pytest.approx(results["pred.parquet"]["nd_score"], abs=1e-6)


def test_plots_name_the_protocol_mark_the_clipping_and_say_when_a_class_has_no_gt(monkeypatch, tmp_path):
    """What each plot shows, read off the matplotlib figures before they are saved."""
    from lt3d.eval import plots

    shown = {}

    def capture(fig, path, style, written):
        ax = fig.axes[0]
        path = path.with_suffix(f".{style.format}")
        shown[path.name] = {
            "title": ax.get_title(),
            "texts": [t.get_text() for t in ax.texts],
            "ylim": ax.get_ylim(),
            "lines": [(tuple(ln.get_xdata()), tuple(ln.get_ydata())) for ln in ax.lines],
        }
        plots.pyplot().close(fig)
        written.append(path)

    monkeypatch.setattr(plots, "save_figure", capture)
    case = make_case(n_samples=8, taxonomy="nuscenes-lt3d", seed=4, empty_classes=1)
    above = []
    for protocol in ("nuscenes", "nuscenes-lt3d"):
        gt, pred = case.gt, case.pred
        if protocol == "nuscenes-lt3d":  # headings turned around: orientation errors near pi
            assert not pred.has("qw")
            pred = pred.with_column("yaw", np.angle(np.exp(1j * (pred.col("yaw").astype(np.float64) + np.pi))))
        if protocol == "nuscenes":
            from lt3d.convert.relabel import relabel

            gt, _ = relabel(gt, load_taxonomy("nuscenes"))
            pred, _ = relabel(pred, load_taxonomy("nuscenes"))
        report = evaluate(gt, pred, protocol, frames=case.frames)
        cfg = load_config(protocol)
        shown.clear()
        plots.write_plots(report, cfg, tmp_path / protocol)
        num_gt = report.summary["lt3d"]["num_gt"]
        with_gt = next(c for c in cfg.class_names if num_gt[c] > 0)
        title = shown[f"{with_gt}_pr.png"]["title"]
        assert title == (f"{with_gt} (nuscenes)" if protocol == "nuscenes" else f"{with_gt} (nuscenes-lt3d LCA=0)")
        # The devkit's dashed markers: a vertical line at min_recall, a horizontal one at min_precision.
        lines = shown[f"{with_gt}_pr.png"]["lines"]
        assert ((cfg.min_recall, cfg.min_recall), (0, 1)) in lines and (
            (0, 1),
            (cfg.min_precision, cfg.min_precision),
        ) in lines
        missing = [c for c in cfg.class_names if num_gt[c] == 0]
        if protocol == "nuscenes-lt3d":
            assert missing  # make_case leaves one class without GT
        for cls in missing:
            assert any(f"no {cls} GT in the evaluated split" in t for t in shown[f"{cls}_pr.png"]["texts"])
        # TP-error axes reach the largest error drawn (orientation errors go up to pi).
        for cls in cfg.class_names:
            tp = shown[f"{cls}_tp.png"]
            drawn = [max(y) for x, y in tp["lines"] if len(y) > 2 and np.isfinite(y).all()]
            assert tp["ylim"][1] >= max([1.5, *drawn]) - 1e-9
            above.extend(d for d in drawn if d > 1.5)
    assert above  # some error curve does exceed 1.5 here, so the check above can fail

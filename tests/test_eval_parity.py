"""Exact parity with nuscenes-devkit 1.2.0 ``DetectionEval`` on random cases (to 1e-9).

Cases stress what differs between implementations: many samples, long-tailed classes, an empty
class, duplicates, misses, sibling confusions, boxes on both sides of the class ranges, tied
scores, NaN velocities, zero-point GT and bike racks.
"""

import numpy as np
import pytest
from support.devkit_bridge import LT3D_CLASS_RANGE_M, LT3D_PROTOCOL, devkit_config, import_devkit, run_devkit

from lt3d.eval import evaluate, load_config
from lt3d.sim.cases import make_case

# Their oracle is a reference toolkit (installed by CI's parity stage).
pytestmark = pytest.mark.parity

TOL = 1e-9


def _compare(ours: dict, theirs: dict, cfg) -> None:
    # The devkit's classes and thresholds drive the comparison, so a class or threshold that our
    # config lacks (or adds) fails here.
    assert set(ours["label_aps"]) == set(theirs["label_aps"])
    for cls in theirs["label_aps"]:
        assert {float(k) for k in ours["label_aps"][cls]} == set(theirs["label_aps"][cls])
        for th in theirs["label_aps"][cls]:
            a = ours["label_aps"][cls][str(float(th))]
            b = theirs["label_aps"][cls][th]
            assert abs(a - b) < TOL, f"AP {cls}@{th}: ours {a} devkit {b}"
        for metric, b in theirs["label_tp_errors"][cls].items():
            a = ours["label_tp_errors"][cls][metric]
            assert (np.isnan(a) and np.isnan(b)) or abs(a - b) < TOL, f"{metric} {cls}: ours {a} devkit {b}"
    assert abs(ours["mean_ap"] - theirs["mean_ap"]) < TOL
    assert abs(ours["nd_score"] - theirs["nd_score"]) < TOL
    for metric in theirs["tp_errors"]:
        assert abs(ours["tp_errors"][metric] - theirs["tp_errors"][metric]) < TOL


def test_nuscenes_config_is_the_devkits_config_factory():
    import_devkit()
    theirs = devkit_config("nuscenes").serialize()
    ours = load_config("nuscenes").serialize()
    for key in (
        "class_range",
        "dist_fcn",
        "dist_ths",
        "dist_th_tp",
        "min_recall",
        "min_precision",
        "max_boxes_per_sample",
        "mean_ap_weight",
    ):
        assert ours[key] == theirs[key], f"{key}: ours {ours[key]} devkit {theirs[key]}"


def test_the_devkits_own_config_file_reads_back_as_the_nuscenes_protocol(tmp_path):
    """The devkit's serialised detection_cvpr_2019 config, passed as --config, is our nuscenes
    protocol (its key names are the devkit's, not our field names).
    """
    import json

    import_devkit()
    (tmp_path / "devkit.json").write_text(json.dumps(devkit_config("nuscenes").serialize()))
    assert load_config("nuscenes", tmp_path / "devkit.json") == load_config("nuscenes")


def test_lt3d_config_is_the_protocol_documents():
    cfg = load_config("nuscenes-lt3d").serialize()
    assert cfg["class_range"] == LT3D_CLASS_RANGE_M
    for key, value in LT3D_PROTOCOL.items():
        assert cfg[key] == value, f"{key}: ours {cfg[key]} protocol.md {value}"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nuscenes_protocol_matches_devkit(seed, matcher):
    import_devkit()
    case = make_case(n_samples=40, gt_per_sample=25, preds_per_sample=150, taxonomy="nuscenes", seed=seed)
    cfg = load_config("nuscenes")
    ours = evaluate(case.gt, case.pred, cfg, frames=case.frames, bike_racks=case.bike_racks).summary
    theirs, _ = run_devkit(case.gt, case.pred, case.frames, case.bike_racks, cfg)
    assert ours["mean_ap"] > 0.05  # a non-trivial case
    _compare(ours, theirs, cfg)


def test_rows_not_grouped_by_sample_match_devkit(matcher):
    """Tables whose rows interleave samples (as a user's concatenation can): the devkit's box order
    is per sample in row order, which our grouping must reproduce for score ties.
    """
    import_devkit()
    case = make_case(
        n_samples=30, gt_per_sample=20, preds_per_sample=120, taxonomy="nuscenes", seed=7, tie_fraction=0.3
    )
    rng = np.random.default_rng(0)
    gt, pred = (t.take(rng.permutation(len(t))) for t in (case.gt, case.pred))
    assert np.any(pred.col("sample_token")[1:] != pred.col("sample_token")[:-1])
    cfg = load_config("nuscenes")
    ours = evaluate(gt, pred, cfg, frames=case.frames, bike_racks=case.bike_racks).summary
    theirs, _ = run_devkit(gt, pred, case.frames, case.bike_racks, cfg)
    assert ours["mean_ap"] > 0.05
    _compare(ours, theirs, cfg)


@pytest.mark.parametrize("seed", [3, 4])
def test_lt3d_standard_ap_matches_devkit_algorithm_with_18_classes(seed, matcher):
    import_devkit()
    case = make_case(n_samples=40, gt_per_sample=30, preds_per_sample=200, taxonomy="nuscenes-lt3d", seed=seed)
    cfg = load_config("nuscenes-lt3d")
    ours = evaluate(case.gt, case.pred, cfg, frames=case.frames, bike_racks=case.bike_racks).summary
    theirs, _ = run_devkit(case.gt, case.pred, case.frames, case.bike_racks, cfg)
    _compare(ours, theirs, cfg)
    assert ours["lt3d"]["mean_ap_lca"]["0"] == ours["mean_ap"]


def test_curves_match_devkit_metric_data():
    import_devkit()
    case = make_case(n_samples=20, gt_per_sample=20, preds_per_sample=100, taxonomy="nuscenes", seed=7)
    cfg = load_config("nuscenes")
    report = evaluate(case.gt, case.pred, cfg, frames=case.frames, bike_racks=case.bike_racks)
    _, md_list = run_devkit(case.gt, case.pred, case.frames, case.bike_racks, cfg)
    for (cls, th), md in md_list.md.items():
        ours = report.details[f"{cls}:{th}"]
        for field in (
            "precision",
            "recall",
            "confidence",
            "trans_err",
            "vel_err",
            "scale_err",
            "orient_err",
            "attr_err",
        ):
            np.testing.assert_allclose(
                getattr(ours, field), getattr(md, field), atol=TOL, rtol=0, err_msg=f"{cls}:{th} {field}"
            )


def test_report_files_load_in_the_devkit(tmp_path):
    """metrics_summary.json -> DetectionMetrics.deserialize and metrics_details.json ->
    DetectionMetricDataList.deserialize; the devkit's own mAP / NDS from the loaded file equal ours.
    """
    import json

    import_devkit()
    from nuscenes.eval.detection.data_classes import DetectionMetricDataList, DetectionMetrics

    case = make_case(n_samples=20, gt_per_sample=20, preds_per_sample=100, taxonomy="nuscenes", seed=8)
    report = evaluate(case.gt, case.pred, "nuscenes", frames=case.frames, bike_racks=case.bike_racks)
    paths = report.write(tmp_path)
    assert [p.name for p in paths] == ["metrics_summary.json", "metrics_details.json"]
    loaded = DetectionMetrics.deserialize(json.loads((tmp_path / "metrics_summary.json").read_text()))
    assert abs(loaded.mean_ap - report.mean_ap) < TOL and abs(loaded.nd_score - report.nd_score) < TOL
    assert np.isnan(loaded.get_label_tp("traffic_cone", "attr_err"))  # NaN survives as NaN, not null
    details = DetectionMetricDataList.deserialize(json.loads((tmp_path / "metrics_details.json").read_text()))
    md = details[("car", 2.0)]
    np.testing.assert_allclose(md.precision, report.details["car:2.0"].precision, atol=TOL, rtol=0)
    assert report.summary["lt3d"]["counts"]["num_samples"] == 20
    # The LT3D protocol's hierarchical curves go to their own file, so the devkit's still loads.
    case18 = make_case(n_samples=10, taxonomy="nuscenes-lt3d", seed=9)
    paths = evaluate(case18.gt, case18.pred, "nuscenes-lt3d", frames=case18.frames).write(tmp_path / "lt3d")
    assert [p.name for p in paths] == ["metrics_summary.json", "metrics_details.json", "metrics_details_lca.json"]
    details18 = DetectionMetricDataList.deserialize(json.loads(paths[1].read_text()))
    assert ("child", 1.0) in details18.md

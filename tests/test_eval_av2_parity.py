"""Parity of the av2-lt3d protocol's AV2 metrics with av2 0.3.6 ``evaluate`` (3-decimal rounding)."""


import numpy as np
import pytest

from lt3d.data.av2_cuboids import boxes_to_av2_arrow
from lt3d.eval import evaluate
from lt3d.sim.cases import make_case
from lt3d.tables.schema import Frame
from lt3d.tables.table import Table

# Their oracle is a reference toolkit (installed by CI's parity stage).
pytestmark = pytest.mark.parity


def import_av2():
    from conftest import require_reference

    return require_reference("av2.evaluation.detection.eval", "av2")


def to_av2_ego_case(seed: int):
    """A random case moved into per-sweep ego frames, with AV2 sample tokens."""
    case = make_case(n_samples=12, gt_per_sample=40, preds_per_sample=300, taxonomy="av2", seed=seed,
                     max_range_m=70, tie_fraction=0.0, with_bike_racks=False)
    ego = dict(zip(case.frames.col("sample_token"), np.stack([case.frames.col("ego_x"), case.frames.col("ego_y")], 1)))
    logs = {t: (f"log{i % 3}", 315966265000000000 + i * 100_000_000) for i, t in enumerate(case.frames.col("sample_token"))}

    def move(table: Table) -> Table:
        tokens = table.col("sample_token")
        off = np.stack([ego[t] for t in tokens]) if len(tokens) else np.zeros((0, 2))
        out = table.with_column("x", table.col("x") - off[:, 0]).with_column("y", table.col("y") - off[:, 1])
        out = out.with_column("sample_token", [f"{logs[t][0]}:{logs[t][1]}" for t in tokens])
        from dataclasses import replace
        return replace(out, frame=Frame.EGO, samples=None)

    gt = move(case.gt)
    gt = gt.with_column("num_lidar_pts", gt.col("num_lidar_pts"))
    return gt, move(case.pred)


@pytest.mark.parametrize("seed", [0, 1])
def test_av2_metrics_match_av2_devkit(seed):
    av2_eval = import_av2()
    from av2.evaluation.detection.utils import DetectionCfg

    from lt3d.taxonomy import load_taxonomy

    classes = load_taxonomy("av2").classes
    gt, pred = to_av2_ego_case(seed)
    ours = evaluate(gt, pred, "av2-lt3d").summary["av2"]
    dts = boxes_to_av2_arrow(pred).to_pandas()
    gts = boxes_to_av2_arrow(gt).to_pandas()
    gts["score"] = -1.0
    cfg = DetectionCfg(categories=classes, eval_only_roi_instances=False, max_range_m=50.0)
    _, _, metrics = av2_eval.evaluate(dts, gts, cfg, n_jobs=1)
    assert metrics.loc["AVERAGE_METRICS", "AP"] > 0.05
    for name in [*classes, "AVERAGE_METRICS"]:
        for col in ("AP", "ATE", "ASE", "AOE", "CDS"):
            a, b = ours[name][col], float(metrics.loc[name, col])
            assert abs(a - b) < 1e-9, f"{name} {col}: ours {a} av2 {b}"


def test_av2_hierarchical_ap_is_one_to_one_unlike_av2():
    """Two detections of one GT (0.1 m and 0.2 m off) and a second GT 30 m away: one-to-one
    matching gives AP 0.5 at LCA 0 (the duplicate is an FP). av2's accumulate_hierarchy marks a
    stale GT index as taken, so there the duplicate becomes a second TP (AP 1.0, per the notes'
    reading of its code)."""
    from lt3d.tables.schema import TableKind
    from lt3d.tables.table import table_from_columns

    token = "log0:315966265000000000"

    def boxes(xs, ys, scores=None):
        n = len(xs)
        cols = {"sample_token": [token] * n, "label": ["REGULAR_VEHICLE"] * n, "x": xs, "y": ys, "z": [0.0] * n,
                "length": [4.0] * n, "width": [2.0] * n, "height": [1.5] * n, "yaw": [0.0] * n,
                "vx": [0.0] * n, "vy": [0.0] * n, "num_lidar_pts": [10] * n}
        if scores is not None:
            cols["score"] = scores
        return table_from_columns(cols, TableKind.BOXES3D, frame=Frame.EGO, taxonomy="av2")

    gt = boxes([10.0, 10.0], [0.0, 30.0])
    pred = boxes([10.1, 10.2], [0.0, 0.0], [0.9, 0.8])
    ours = evaluate(gt, pred, "av2-lt3d").summary["lt3d"]["lca_aps"]["0"]["REGULAR_VEHICLE"]
    assert all(v == pytest.approx(0.5) for v in ours.values())
    # av2 0.3.6 itself: its evaluate_hierarchy reshapes the 11-column (cuboid + score) detection
    # array to 10 columns and raises on this case, so call its accumulate_hierarchy directly.
    import_av2()
    from av2.evaluation.detection.utils import DetectionCfg, accumulate_hierarchy

    cuboid = lambda x, y, score: [x, y, 0.0, 4.0, 2.0, 1.5, 1.0, 0.0, 0.0, 0.0, score]  # noqa: E731
    dts = np.array([cuboid(10.1, 0.0, 0.9), cuboid(10.2, 0.0, 0.8)])
    gts = np.array([cuboid(10.0, 0.0, -1.0), cuboid(10.0, 30.0, -1.0)])
    uuids = np.array([["log0", 315966265000000000]] * 2, dtype=object)
    cats = np.array(["REGULAR_VEHICLE"] * 2, dtype=object)
    cfg = DetectionCfg(categories=("REGULAR_VEHICLE",), eval_only_roi_instances=False)
    theirs, _, _ = accumulate_hierarchy(dts, gts, cats, cats, uuids, uuids.copy(), "REGULAR_VEHICLE",
                                        ("REGULAR_VEHICLE",), "LCA0", cfg)
    assert theirs == pytest.approx(1.0)  # the duplicate counted as a second TP: av2's stale-index bug


@pytest.mark.parametrize("detections, ground_truth, expected", [
    ("detections_identity", "identity", {"AP": 1.0, "ATE": 0.0, "ASE": 0.0, "AOE": 0.0}),
    ("detections_assignment", "labels", {"AP": 0.999}),
    ("detections", "labels", {"ATE": 0.017, "ASE": 0.033, "AOE": 0.524}),
])
def test_av2_published_reference_results(av2_root, detections, ground_truth, expected):
    """av2-api's own test oracles for its eval_toy files (``../shared/data/real/README.md``: one class,
    REGULAR_VEHICLE, no ROI, other settings default; AVERAGE_METRICS rounded to 3 decimals)."""
    from lt3d.convert.av2 import read_av2_boxes
    from lt3d.eval.av2_metric import evaluate_av2

    toy = av2_root / "eval_toy"
    pred = read_av2_boxes(toy / f"{detections}.feather")
    if ground_truth == "identity":
        # "itself, with num_interior_pts set to 1 for all 6 rows"
        gt = pred.with_column("num_lidar_pts", np.ones(len(pred), np.int64))
    else:
        gt = read_av2_boxes(toy / f"{ground_truth}.feather")
    ours = evaluate_av2(gt, pred, ("REGULAR_VEHICLE",))["AVERAGE_METRICS"]
    for metric, value in expected.items():
        assert ours[metric] == pytest.approx(value, abs=5e-4), f"{detections} {metric}: ours {ours[metric]}, av2 {value}"

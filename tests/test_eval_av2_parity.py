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
    from helpers import require_reference

    return require_reference("av2.evaluation.detection.eval", "av2")


def to_av2_ego_case(seed: int):
    """A random case moved into per-sweep ego frames, with AV2 sample tokens."""
    case = make_case(
        n_samples=12,
        gt_per_sample=40,
        preds_per_sample=300,
        taxonomy="av2",
        seed=seed,
        max_range_m=70,
        tie_fraction=0.0,
        with_bike_racks=False,
    )
    ego = dict(zip(case.frames.col("sample_token"), np.stack([case.frames.col("ego_x"), case.frames.col("ego_y")], 1)))
    logs = {
        t: (f"log{i % 3}", 315966265000000000 + i * 100_000_000) for i, t in enumerate(case.frames.col("sample_token"))
    }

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
    reading of its code).
    """
    from lt3d.tables.schema import TableKind
    from lt3d.tables.table import table_from_columns

    token = "log0:315966265000000000"

    def boxes(xs, ys, scores=None):
        n = len(xs)
        cols = {
            "sample_token": [token] * n,
            "label": ["REGULAR_VEHICLE"] * n,
            "x": xs,
            "y": ys,
            "z": [0.0] * n,
            "length": [4.0] * n,
            "width": [2.0] * n,
            "height": [1.5] * n,
            "yaw": [0.0] * n,
            "vx": [0.0] * n,
            "vy": [0.0] * n,
            "num_lidar_pts": [10] * n,
        }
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
    theirs, _, _ = accumulate_hierarchy(
        dts, gts, cats, cats, uuids, uuids.copy(), "REGULAR_VEHICLE", ("REGULAR_VEHICLE",), "LCA0", cfg
    )
    assert theirs == pytest.approx(1.0)  # the duplicate counted as a second TP: av2's stale-index bug


@pytest.mark.parametrize(
    "detections, ground_truth, expected",
    [
        ("detections_identity", "identity", {"AP": 1.0, "ATE": 0.0, "ASE": 0.0, "AOE": 0.0}),
        ("detections_assignment", "labels", {"AP": 0.999}),
        ("detections", "labels", {"ATE": 0.017, "ASE": 0.033, "AOE": 0.524}),
    ],
)
def test_av2_published_reference_results(av2_root, detections, ground_truth, expected):
    """av2-api's own test oracles for its eval_toy files (``../shared/data/real/README.md``: one class,
    REGULAR_VEHICLE, no ROI, other settings default; AVERAGE_METRICS rounded to 3 decimals).
    """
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
        assert ours[metric] == pytest.approx(value, abs=5e-4), (
            f"{detections} {metric}: ours {ours[metric]}, av2 {value}"
        )


def _real_av2_case(av2_root, seed: int):
    """The real AV2 val logs (with their maps) as a GT_DIR, and detections of their GT: jittered
    boxes (some moved by metres, so they cross the ROI's edge), duplicates, and false positives
    scattered up to 60 m around the ego, many of them off the drivable area.
    """
    from lt3d.data.av2 import AV2Dataset

    gt_dir = AV2Dataset(av2_root / "sensor", "val").gt_tables()
    gt = gt_dir.gt
    rng = np.random.default_rng(seed)
    n = len(gt)
    keep = rng.random(n) < 0.8
    pred = gt.filter(keep)
    m = len(pred)
    shift = np.where(rng.random(m) < 0.2, 4.0, 0.4)
    pred = pred.with_column("x", pred.col("x") + rng.normal(0, 1, m) * shift)
    pred = pred.with_column("y", pred.col("y") + rng.normal(0, 1, m) * shift)
    pred = pred.with_column("score", rng.random(m))
    fp = gt.take(rng.integers(0, n, n // 2))
    k = len(fp)
    fp = fp.with_column("x", rng.uniform(-60, 60, k)).with_column("y", rng.uniform(-60, 60, k))
    fp = fp.with_column("score", rng.random(k) * 0.6)
    from lt3d.tables.table import Table as T

    pred = T.concat([pred, fp])
    from dataclasses import replace

    return gt_dir, replace(pred, samples=gt.samples)


def test_roi_mask_equals_av2_on_the_real_logs(av2_root):
    """Box by box: our region-of-interest mask equals av2's ``compute_objects_in_roi_mask`` with
    the log's own map (``ArgoverseStaticMap.from_map_dir(..., build_raster=True)``) and pose, for
    the GT and the detections of both real logs (hundreds of them at the ROI's edge).
    """
    import_av2()
    from av2.evaluation.detection.utils import compute_objects_in_roi_mask
    from av2.map.map_api import ArgoverseStaticMap
    from av2.utils.io import read_city_SE3_ego

    from lt3d.eval.av2_roi import RoiRaster, roi_mask
    from lt3d.tables.roi import polygons_from_table

    gt_dir, pred = _real_av2_case(av2_root, 0)
    assert gt_dir.roi is not None
    rasters = {log: RoiRaster.from_polygons(p) for log, p in polygons_from_table(gt_dir.roi).items()}
    val = av2_root / "sensor" / "val"
    checked = 0
    for table in (gt_dir.gt, pred):
        ours = roi_mask(table, gt_dir.frames, rasters)
        arrow = boxes_to_av2_arrow(table).to_pandas()
        cols = ["tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m", "qw", "qx", "qy", "qz"]
        for log in arrow["log_id"].unique():
            avm = ArgoverseStaticMap.from_map_dir(val / log / "map", build_raster=True)
            poses = read_city_SE3_ego(val / log)
            for stamp in arrow.loc[arrow["log_id"] == log, "timestamp_ns"].unique():
                rows = np.flatnonzero(((arrow["log_id"] == log) & (arrow["timestamp_ns"] == stamp)).to_numpy())
                theirs = compute_objects_in_roi_mask(
                    arrow.iloc[rows][cols].to_numpy().astype(float), poses[int(stamp)], avm
                )
                assert np.array_equal(ours[rows], theirs), (log, stamp)
                checked += len(rows)
    assert checked == len(gt_dir.gt) + len(pred)
    inside = roi_mask(pred, gt_dir.frames, rasters)
    assert 0.2 < inside.mean() < 0.95  # both sides of the edge are exercised


def test_av2_metrics_with_roi_match_av2_on_the_real_logs(av2_root):
    """``eval --protocol av2-lt3d`` with the GT_DIR's roi.parquet equals av2 0.3.6's own
    ``evaluate(..., eval_only_roi_instances=True, dataset_dir=...)`` per class (after av2's
    3-decimal rounding, to 1e-9), and differs from the unpruned figures.
    """
    av2_eval = import_av2()
    from av2.evaluation.detection.utils import DetectionCfg

    from lt3d.taxonomy import load_taxonomy

    gt_dir, pred = _real_av2_case(av2_root, 1)
    classes = load_taxonomy("av2").classes
    report = evaluate(gt_dir.gt, pred, "av2-lt3d", frames=gt_dir.frames, roi=gt_dir.roi)
    ours = report.summary["av2"]
    dts = boxes_to_av2_arrow(pred).to_pandas()
    gts = boxes_to_av2_arrow(gt_dir.gt).to_pandas()
    gts["score"] = -1.0
    cfg = DetectionCfg(
        categories=classes, eval_only_roi_instances=True, dataset_dir=av2_root / "sensor" / "val", max_range_m=50.0
    )
    _, _, metrics = av2_eval.evaluate(dts, gts, cfg, n_jobs=1)
    with_gt = [c for c in classes if metrics.loc[c, "AP"] > 0]
    assert len(with_gt) >= 4
    for name in [*classes, "AVERAGE_METRICS"]:
        for col in ("AP", "ATE", "ASE", "AOE", "CDS"):
            a, b = ours[name][col], float(metrics.loc[name, col])
            assert abs(a - b) < 1e-9, f"{name} {col}: ours {a} av2 {b}"
    unpruned = evaluate(gt_dir.gt, pred, "av2-lt3d", frames=gt_dir.frames).summary["av2"]
    assert unpruned != ours
    block = report.summary["lt3d"]["roi"]
    assert block["gt_kept"] < block["gt_total"] and block["pred_kept"] < block["pred_total"]

"""Late fusion: the Bayesian rule by hand, the assignment against a brute force over all matchings,
the stage's branches (fused, relabelled in each mode, down-weighted, unseen, dropped, several
cameras), the calibration-overlap guard, calibration fitting, and bad input.
"""

import itertools
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_fusion import boxes2d, boxes3d, camera_rig, opencv_projection

from lt3d.errors import LT3DError
from lt3d.fusion import Evidence
from lt3d.fusion.calibration import Calibration, ClassCalibration, bayes_fuse, samples_digest
from lt3d.fusion.latefusion import LateFusion, assign_by_gain


def test_bayes_rule_hand_computed():
    # a = 0.6, b = 0.7, p = 0.1: (0.42 / 0.1) / (4.2 + 0.4 * 0.3 / 0.9) = 4.2 / 4.3333...
    assert bayes_fuse(np.array([0.6]), np.array([0.7]), np.array([0.1]))[0] == pytest.approx(4.2 / (4.2 + 0.12 / 0.9))
    # Two weak detectors below the prior's odds pull the score down: a = b = 0.05, p = 0.1.
    low = bayes_fuse(np.array([0.05]), np.array([0.05]), np.array([0.1]))[0]
    assert low == pytest.approx((0.0025 / 0.1) / (0.0025 / 0.1 + 0.9025 / 0.9)) and low < 0.05
    # a = p leaves b unchanged (the 2D evidence is as informative as the prior).
    assert bayes_fuse(np.array([0.1]), np.array([0.37]), np.array([0.1]))[0] == pytest.approx(0.37)


def brute_best_gain(iou, thr):
    """Max over all one-to-one matchings (of pairs with IoU > thr) of sum(IoU - thr)."""
    n, m = iou.shape
    best = 0.0
    for k in range(1, min(n, m) + 1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                if all(iou[r, c] > thr for r, c in zip(rows, cols)):
                    best = max(best, sum(iou[r, c] - thr for r, c in zip(rows, cols)))
    return best


@given(st.integers(1, 4), st.integers(1, 4), st.integers(0, 2**31 - 1), st.sampled_from([0.3, 0.5]))
def test_assignment_is_the_best_matching(n, m, seed, thr):
    iou = np.random.default_rng(seed).choice([0.0, 0.2, 0.4, 0.5, 0.55, 0.7, 0.9, 1.0], size=(n, m))
    rows, cols = assign_by_gain(np.where(iou > thr, iou - thr, 0.0))
    assert len(set(rows)) == len(rows) and len(set(cols)) == len(cols)  # one-to-one
    assert all(iou[r, c] > thr for r, c in zip(rows, cols))
    assert float(np.sum(iou[rows, cols] - thr)) == pytest.approx(brute_best_gain(iou, thr), abs=1e-12)


CAL = Calibration(
    taxonomy="nuscenes-lt3d",
    method="test",
    classes={c: ClassCalibration(c=2.0, p=0.1) for c in ("car", "child", "adult", "stroller", "barrier")},
)


def scene():
    """CAM_FRONT (yaw 0) and CAM_LEFT (yaw 90 deg) at the origin. LiDAR rows:
    0 child ahead (matched by a child 2D box), 1 child ahead (no 2D box: down-weighted),
    2 child behind (unseen), 3 child ahead scoring 0.05 (dropped), 4 car ahead matched by a
    barrier 2D box (other superclass), 5 child ahead matched by an adult 2D box (same superclass),
    6 stroller at 45 deg (in both cameras; matched in both).
    """
    rows = [
        ("s0", "child", 10, 0, 1, 0.7),
        ("s0", "child", 10, 6, 1, 0.6),
        ("s0", "child", -10, 0, 1, 0.5),
        ("s0", "child", 12, -3, 1, 0.05),
        ("s0", "car", 20, -6, 1, 0.8, 4, 2, 1.5),
        ("s0", "child", 14, 3, 1, 0.4),
        ("s0", "stroller", 8, 8, 1, 0.3),
    ]
    cams = camera_rig([("s0", "CAM_FRONT", 0.0), ("s0", "CAM_LEFT", np.pi / 2)])
    front, _ = opencv_projection(rows, 0.0)
    left, _ = opencv_projection(rows, np.pi / 2)
    dets = boxes2d(
        [
            ("s0", "CAM_FRONT", "child", *front[0]),
            ("s0", "CAM_FRONT", "barrier", *front[4]),
            ("s0", "CAM_FRONT", "adult", *front[5]),
            ("s0", "CAM_FRONT", "stroller", *front[6]),
            ("s0", "CAM_LEFT", "stroller", *left[6]),
            ("s0", "CAM_FRONT", "car", 0, 0, 5, 5),
        ]
    )
    # 2D scores: child 0.4, barrier 0.9, adult 0.5, stroller 0.3 (front) and 0.45 (left), a stray car 0.9.
    dets = dets.with_column("score", np.array([0.4, 0.9, 0.5, 0.3, 0.45, 0.9]))
    return boxes3d(rows), Evidence(boxes2d=dets, cameras=cams)


def fused(a2, s3, c=2.0, p=0.1):
    return float(bayes_fuse(np.array([min(c * a2, 1 - 1e-6)]), np.array([s3]), np.array([p]))[0])


@pytest.mark.parametrize("relabel", ["always", "same-superclass", "never"])
def test_stage_branches(relabel):
    lidar, evidence = scene()
    result = LateFusion(calibration=CAL, relabel=relabel)(lidar, evidence)
    out = result.table
    assert list(out.col("keep_me")) == [0, 1, 2, 4, 5, 6]  # row 3 (0.05 <= 0.1) dropped, order kept
    score = dict(zip(out.col("keep_me"), out.col("score")))
    label = dict(zip(out.col("keep_me"), out.col("label")))
    assert score[0] == pytest.approx(fused(0.4, 0.7)) and label[0] == "child"
    assert score[1] == pytest.approx(0.6 * 0.3)  # visible, no 2D box
    assert score[2] == pytest.approx(0.5)  # behind both cameras
    # Row 6: front gives fused(0.3, 0.3), left fused(0.45, 0.3): the higher (left) wins.
    assert score[6] == pytest.approx(fused(0.45, 0.3)) and fused(0.45, 0.3) > fused(0.3, 0.3)
    camera = dict(zip(out.col("keep_me"), out.col("fusion_matched_camera")))
    assert camera[6] == "CAM_LEFT" and camera[0] == "CAM_FRONT" and camera[1] is None and camera[2] is None
    expected = {
        "always": {4: ("barrier", 0.9), 5: ("adult", 0.5)},
        "same-superclass": {4: ("car", 0.8), 5: ("adult", 0.5)},
        "never": {4: ("car", 0.8), 5: ("child", 0.4)},
    }[relabel]
    for row, (lab, s) in expected.items():
        assert label[row] == lab and score[row] == pytest.approx(s), (relabel, row)
        assert camera[row] == "CAM_FRONT"  # matched either way: never down-weighted
    assert list(out.col("fusion_source_label")) == ["child", "child", "child", "car", "child", "stroller"]
    totals = result.summaries[0].totals()
    relabelled = {"always": 2, "same-superclass": 1, "never": 0}[relabel]
    assert totals == {
        "fused": 2,
        "relabelled": relabelled,
        "matched_unchanged": 2 - relabelled,
        "down_weighted": 1,
        "unseen": 1,
        "dropped": 1,
    }
    assert list(lidar.col("score")) == [0.7, 0.6, 0.5, 0.05, 0.8, 0.4, 0.3]  # input untouched


def test_preset_values_and_provenance():
    stage = LateFusion.from_preset("lt3d-lf")
    cal = stage.active_calibration
    assert (stage.min_lidar_score, stage.min_2d_score, stage.iou_threshold, stage.relabel, stage.unmatched_factor) == (
        0.1,
        0.2,
        0.5,
        "always",
        0.3,
    )
    # The follow-up's published per-class factors (reference notes §9.1), p = 0.1 for every class.
    assert (cal.classes["child"].c, cal.classes["adult"].c, cal.classes["car"].c, cal.classes["debris"].c) == (
        4.1,
        0.3,
        0.6,
        0.5,
    )
    assert len(cal.classes) == 18 and {k.p for k in cal.classes.values()} == {0.1}
    lidar, evidence = scene()
    out = stage(lidar, evidence).table
    assert out.provenance[-1]["stage"] == "latefusion"
    assert out.provenance[-1]["parameters"]["calibration"]["method"] == "preset:lt3d-lf"
    # child 2D score 0.4 is >= 0.2, c = 4.1: a = 1 - 1e-6 (clipped), so the fused score is ~1.
    assert out.col("score")[0] == pytest.approx(fused(0.4, 0.7, c=4.1), rel=1e-9) and out.col("score")[0] > 0.999


def test_calibration_overlap_guard_and_file_round_trip(tmp_path):
    lidar, evidence = scene()
    samples = ("s0", "other")
    cal = Calibration(
        taxonomy="nuscenes-lt3d",
        classes=CAL.classes,
        method="coordinate",
        samples=samples,
        samples_sha256=samples_digest(samples),
    )
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(cal.to_json()))
    loaded = Calibration.read(path)
    assert loaded == cal and loaded.source == str(path)
    with pytest.raises(LT3DError, match=r"1 sample\(s\) of the LiDAR table were used to fit the calibration"):
        LateFusion(calibration=loaded)(lidar, evidence)
    out = LateFusion(calibration=loaded, allow_calibration_overlap=True)(lidar, evidence).table
    assert out.provenance[-1]["parameters"]["allow_calibration_overlap"] is True
    spec = json.loads(path.read_text())
    spec["samples"] = ["s1", "other"]  # edited by hand: the digest no longer matches
    path.write_text(json.dumps(spec))
    with pytest.raises(LT3DError, match="samples_sha256 does not match"):
        Calibration.read(path)


def test_bad_input():
    lidar, evidence = scene()
    with pytest.raises(LT3DError, match="needs `cameras`"):
        LateFusion(calibration=CAL)(lidar, Evidence(boxes2d=evidence.boxes2d))
    other = Calibration(taxonomy="av2", method="test", classes={"BUS": ClassCalibration()})
    with pytest.raises(LT3DError, match="calibration .* is for 'av2'"):
        LateFusion(calibration=other)(lidar, evidence)
    partial = Calibration(taxonomy="nuscenes-lt3d", method="test", classes={"child": ClassCalibration()})
    with pytest.raises(LT3DError, match="lacks class"):
        LateFusion(calibration=partial)(lidar, evidence)
    with pytest.raises(LT3DError, match="relabel must be one of"):
        LateFusion(relabel="sometimes")
    with pytest.raises(LT3DError, match="prior p must be in"):
        Calibration(taxonomy="nuscenes-lt3d", method="x", classes={"car": ClassCalibration(p=0.0)})


def test_coordinate_search_on_known_objectives():
    from lt3d.fusion.calibration_fit import coordinate_search

    peak = lambda top: lambda c: -abs(c - top)  # noqa: E731
    assert coordinate_search(peak(1.37), 0.6, 0.1) == pytest.approx(1.4)  # climbs up to the nearest grid point
    assert coordinate_search(peak(0.22), 0.6, 0.1) == pytest.approx(0.2)  # +0.1 is worse: goes down
    assert coordinate_search(peak(0.6), 0.6, 0.1) == pytest.approx(0.6)  # neither direction improves
    assert coordinate_search(peak(-3.0), 0.3, 0.1) == pytest.approx(0.0)  # never below 0
    flat = lambda c: 1.0  # noqa: E731
    assert coordinate_search(flat, 2.0, 0.1) == 2.0  # ties are not improvements


def split_world(n=80):
    from dataclasses import replace as dc_replace

    from lt3d.sim.detectors import simulate_2d, simulate_lidar, simulate_world

    world = simulate_world(n_samples=n, gt_per_sample=25, seed=4)
    lidar, b2d = simulate_lidar(world, max_per_sample=200), simulate_2d(world, max_per_camera=30)
    tokens = np.array(world.frames.col("sample_token"), dtype=object)
    halves = tokens[: n // 2], tokens[n // 2 :]

    def part(table, half):
        keep = np.isin(table.col("sample_token").astype(str), half.astype(str))
        out = table.filter(keep)
        return dc_replace(out, samples=tuple(half)) if table.samples is not None else out

    return world, [
        (
            part(lidar, h),
            part(b2d, h),
            part(world.cameras, h),
            part(world.gt, h),
            part(world.frames, h),
            part(world.bike_racks, h),
        )
        for h in halves
    ]


def write_split_world(folder, splits, names):
    """Each split's tables as ``<name>_lidar|b2d|cams.parquet`` and its GT_DIR ``<name>_gt`` (with
    the projected 2D GT) under ``folder``; returns name -> {"lidar", "b2d", "cams"} paths.
    """
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.tables import write_parquet
    from lt3d.tables.gt_dir import GTDir, write_gt_dir

    paths = {}
    for name, (lidar, b2d, cams, gt, frames, racks) in zip(names, splits):
        for kind, table in (("lidar", lidar), ("b2d", b2d), ("cams", cams)):
            write_parquet(table, folder / f"{name}_{kind}.parquet")
        write_gt_dir(
            folder / f"{name}_gt",
            GTDir(gt=gt, frames=frames, cameras=cams, bike_racks=racks, gt2d=project_gt_2d(gt, cams)),
        )
        paths[name] = {k: folder / f"{name}_{k}.parquet" for k in ("lidar", "b2d", "cams")}
    return paths


def test_calibration_is_fitted_on_one_split_and_guards_the_other():
    from lt3d.eval import evaluate
    from lt3d.fusion.calibration_fit import fit_coordinate

    _, ((l_cal, b_cal, c_cal, gt_cal, f_cal, r_cal), (l_val, b_val, c_val, gt_val, f_val, r_val)) = split_world()
    stage = LateFusion.from_preset("lt3d-lf")
    start = stage.active_calibration
    tuned = []
    fitted = fit_coordinate(
        stage,
        l_cal,
        Evidence(boxes2d=b_cal, cameras=c_cal),
        gt_cal,
        f_cal,
        r_cal,
        progress=lambda cls, c0, c1: tuned.append((cls, c0, c1)),
    )
    assert fitted.method == "coordinate" and set(fitted.samples) == set(l_cal.sample_list())
    assert tuned and any(c0 != c1 for _, c0, c1 in tuned)
    # On the calibration split, each fitted class's AP (full evaluation of the fused table) is at
    # least its AP with the starting value.
    fused_start = stage(l_cal, Evidence(boxes2d=b_cal, cameras=c_cal)).table
    fused_fit = LateFusion.from_preset("lt3d-lf", calibration=fitted, allow_calibration_overlap=True)(
        l_cal, Evidence(boxes2d=b_cal, cameras=c_cal)
    ).table
    ap_start = evaluate(gt_cal, fused_start, "nuscenes-lt3d", frames=f_cal, bike_racks=r_cal).summary["mean_dist_aps"]
    ap_fit = evaluate(gt_cal, fused_fit, "nuscenes-lt3d", frames=f_cal, bike_racks=r_cal).summary["mean_dist_aps"]
    for cls, c0, c1 in tuned:
        assert ap_fit[cls] >= ap_start[cls] - 1e-12, (cls, c0, c1, ap_start[cls], ap_fit[cls])
        assert start.classes[cls].c == c0
    # Fusing the calibration split again is refused; the held-out split is fused.
    with pytest.raises(LT3DError, match="were used to fit the calibration"):
        LateFusion.from_preset("lt3d-lf", calibration=fitted)(l_cal, Evidence(boxes2d=b_cal, cameras=c_cal))
    out = LateFusion.from_preset("lt3d-lf", calibration=fitted)(l_val, Evidence(boxes2d=b_val, cameras=c_val)).table
    assert len(out) > 0 and set(out.sample_list()) == set(l_val.sample_list())


@pytest.mark.slow
def test_cli_calibrate_latefuse_run_and_toml(tmp_path, run_cli):
    paths = write_split_world(tmp_path, split_world(60)[1], ("cal", "val"))
    cal, val = paths["cal"], paths["val"]
    code, out, err = run_cli(
        "calibrate",
        "--lidar",
        cal["lidar"],
        "--boxes2d",
        cal["b2d"],
        "--cameras",
        cal["cams"],
        "--gt",
        tmp_path / "cal_gt",
        "-o",
        tmp_path / "calib.json",
    )
    assert code == 0, err
    calib = json.loads((tmp_path / "calib.json").read_text())
    assert calib["method"] == "coordinate" and calib["num_samples"] == 30 and "c fitted for" in out
    code, out, err = run_cli(
        "calibrate",
        "--lidar",
        cal["lidar"],
        "--boxes2d",
        cal["b2d"],
        "--cameras",
        cal["cams"],
        "--gt",
        tmp_path / "cal_gt",
        "--method",
        "platt",
        "-o",
        tmp_path / "platt.json",
    )
    assert code == 0, err
    assert json.loads((tmp_path / "platt.json").read_text())["method"] == "platt" and "Platt coefficients" in out
    common = ("--boxes2d", val["b2d"], "--cameras", val["cams"])
    code, out, err = run_cli(
        "latefuse",
        "--lidar",
        val["lidar"],
        *common,
        "--calibration",
        tmp_path / "calib.json",
        "-o",
        tmp_path / "lf.parquet",
    )
    assert code == 0, err
    assert "latefusion: per-class summary" in out and "relabelled" in out
    code, _, err = run_cli(
        "latefuse", "--lidar", val["lidar"], *common, "--preset", "lt3d-lf", "-o", tmp_path / "lf_preset.parquet"
    )
    assert code == 0, err
    code, _, err = run_cli(
        "run",
        "--lidar",
        val["lidar"],
        *common,
        "--stage",
        "latefusion:preset=lt3d-lf",
        "-o",
        tmp_path / "lf_run.parquet",
    )
    assert code == 0, err
    import pyarrow.parquet as pq

    a, b = pq.read_table(tmp_path / "lf_preset.parquet"), pq.read_table(tmp_path / "lf_run.parquet")
    assert a.num_rows > 0 and a.column("score").to_pylist() == b.column("score").to_pylist()
    toml = tmp_path / "pipe.toml"
    toml.write_text(
        f'[[stage]]\ntype = "rescore"\n\n'
        f'[[stage]]\ntype = "latefusion"\ncalibration = "{tmp_path / "calib.json"}"\nrelabel = "never"\n'
    )
    code, _, err = run_cli(
        "run", "--lidar", val["lidar"], *common, "--pipeline", toml, "-o", tmp_path / "lf_toml.parquet"
    )
    assert code == 0, err
    # Bad input: one line, exit 1, nothing written.
    code, _, err = run_cli(
        "latefuse",
        "--lidar",
        cal["lidar"],
        "--boxes2d",
        cal["b2d"],
        "--cameras",
        cal["cams"],
        "--calibration",
        tmp_path / "calib.json",
        "-o",
        tmp_path / "bad.parquet",
    )
    assert code == 1 and "were used to fit the calibration" in err and not (tmp_path / "bad.parquet").exists()
    code, _, err = run_cli("latefuse", "--lidar", val["lidar"], *common, "-o", tmp_path / "bad.parquet")
    assert code == 1 and "exactly one of --preset" in err
    code, _, err = run_cli(
        "latefuse",
        "--lidar",
        val["lidar"],
        "--boxes2d",
        val["b2d"],
        "--cameras",
        val["lidar"],
        "--preset",
        "lt3d-lf",
        "-o",
        tmp_path / "bad.parquet",
    )
    assert code == 1 and "Traceback" not in err and not (tmp_path / "bad.parquet").exists()


@pytest.mark.parity
def test_logistic_fit_equals_scikit_learn():
    from helpers import require_reference

    sklearn = require_reference("sklearn.linear_model", "scikit-learn")
    from lt3d.fusion.calibration import logit
    from lt3d.fusion.calibration_fit import logistic_fit

    rng = np.random.default_rng(0)
    score = rng.uniform(0.01, 0.99, 400)
    is_tp = rng.random(400) < 1 / (1 + np.exp(-(2.0 * logit(score) - 0.5)))
    ours = logistic_fit(score, is_tp, l2=0.0)
    ref = sklearn.LogisticRegression(C=np.inf, tol=1e-10, max_iter=1000).fit(logit(score)[:, None], is_tp)
    assert ours == pytest.approx((ref.coef_[0, 0], ref.intercept_[0]), abs=1e-4)
    assert logistic_fit(score[:5], is_tp[:5]) is None and logistic_fit(score, np.ones(400, bool)) is None


def test_lidar_tp_labels_by_hand():
    """Two GT cars at (10, 0) and (20, 0); predictions by score: 0.9 at (10.5, 0) takes the first,
    0.8 at (10.2, 0) finds it taken and the second 9.8 m away (FP), 0.7 at (21.5, 0) takes the
    second (1.5 m < 2 m), 0.6 child at (10, 0) has no child GT (FP).
    """
    from test_eval import boxes as eval_boxes

    from lt3d.eval import load_config
    from lt3d.fusion.calibration_fit import lidar_tp_labels

    gt = eval_boxes([("car", 10, 0), ("car", 20, 0)], gt=True)
    pred = eval_boxes([("car", 21.5, 0, 0.7), ("car", 10.5, 0, 0.9), ("child", 10, 0, 0.6), ("car", 10.2, 0, 0.8)])
    rows, is_tp = lidar_tp_labels(pred, gt, None, None, load_config("nuscenes-lt3d"))
    assert dict(zip(rows.tolist(), is_tp.tolist())) == {0: True, 1: True, 2: False, 3: False}


def test_platt_calibration_on_a_held_out_split(tmp_path, run_cli):
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.fusion.calibration import calibrated
    from lt3d.fusion.calibration_fit import fit_platt

    _, ((l_cal, b_cal, c_cal, gt_cal, f_cal, r_cal), (l_val, b_val, c_val, *_)) = split_world()
    stage = LateFusion.from_preset("lt3d-lf")
    gt2d = project_gt_2d(gt_cal, c_cal)
    fitted = fit_platt(stage, l_cal, Evidence(boxes2d=b_cal, cameras=c_cal), gt_cal, f_cal, gt2d, r_cal)
    assert fitted.method == "platt" and set(fitted.samples) == set(l_cal.sample_list())
    car = fitted.classes["car"]
    assert car.platt_3d is not None and car.platt_2d is not None
    assert car.platt_3d[0] > 0 and car.platt_2d[0] > 0  # higher scores are likelier TPs in this world
    assert 0.01 <= car.p <= 0.99
    # The stage uses the fitted maps: a matched car's fused score follows them.
    probs = calibrated(np.array([0.2, 0.8]), np.array([0, 0]), None, np.array([car.platt_3d]))
    assert probs[1] > probs[0]
    out = LateFusion.from_preset("lt3d-lf", calibration=fitted)(l_val, Evidence(boxes2d=b_val, cameras=c_val)).table
    assert len(out) > 0
    with pytest.raises(LT3DError, match="needs the 2D ground truth"):
        fit_platt(stage, l_cal, Evidence(boxes2d=b_cal, cameras=c_cal), gt_cal, f_cal, None, r_cal)

"""The ``lt3d-lf-ijcv`` preset (the IJCV late-fusion release's final rule) against an independent
re-implementation of the release (``ijcv_reference``: its projection, its solver ``lap.lapjv``, its
loops), on generated worlds perturbed to exercise every branch; each branch by hand; the preset's
numbers against the release's configs as the reference module copies them; calibration on val.
"""

import json

import numpy as np
import pytest
from support import ijcv_reference as ref
from test_fusion import boxes2d, boxes3d, camera_rig, opencv_projection

from lt3d.errors import LT3DError
from lt3d.fusion import Evidence
from lt3d.fusion.latefusion import LateFusion

pytest.importorskip("lap", reason="the release's solver (lap) is a dev dependency: pip install -e .[dev]")


def rows_of(table, columns):
    """The table's rows as dicts of those columns (pyarrow's own conversion, not lt3d's)."""
    return table.data.select(list(columns)).to_pylist()


def perturbed_world(seed: int, n_samples: int = 24):
    """A simulated world whose 2D boxes and LiDAR scores are perturbed so that every branch of the
    rule occurs: 2D children over LiDAR adults, shrunken 2D boxes (IoA-only matches), enlarged ones
    (centre-inside-only matches), rare-class LiDAR scores in the rescue band, and samples missing
    their back cameras (boxes no camera sees).
    """
    from lt3d.sim.detectors import simulate_2d, simulate_lidar, simulate_world

    rng = np.random.default_rng(seed)
    world = simulate_world(n_samples=n_samples, gt_per_sample=30, seed=seed)
    lidar = simulate_lidar(world, seed=seed + 1, max_per_sample=150)
    b2 = simulate_2d(world, seed=seed + 2, max_per_camera=30)
    # 2D: relabel adults as children, shrink some boxes, enlarge others, spread the scores.
    label = b2.col("label").astype(object).copy()
    adult = label == "adult"
    label[adult & (rng.random(len(label)) < 0.5)] = "child"
    box = np.stack([b2.col(c).astype(np.float64) for c in ("x1", "y1", "x2", "y2")], 1)
    centre, half = (box[:, :2] + box[:, 2:]) / 2, (box[:, 2:] - box[:, :2]) / 2
    scale = np.where(rng.random(len(box)) < 0.2, 0.35, np.where(rng.random(len(box)) < 0.2, 3.0, 1.0))
    box = np.concatenate([centre - half * scale[:, None], centre + half * scale[:, None]], 1)
    box = np.clip(box, 0, [1600, 900, 1600, 900])
    score2 = np.clip(b2.col("score").astype(np.float64) * rng.uniform(0.6, 1.4, len(box)), 0.01, 0.999)
    b2 = b2.with_column("label", label).with_column("score", score2)
    for k, c in enumerate(("x1", "y1", "x2", "y2")):
        b2 = b2.with_column(c, box[:, k])
    b2 = b2.filter((box[:, 2] - box[:, 0] > 1) & (box[:, 3] - box[:, 1] > 1))
    # LiDAR: a third of the rare-class boxes into the rescue band (0.05, 0.08].
    s3 = lidar.col("score").astype(np.float64).copy()
    rare = np.isin(lidar.col("label").astype(str), sorted(ref.RESCUE))
    band = rare & (rng.random(len(s3)) < 0.33)
    s3[band] = rng.uniform(0.051, 0.079, band.sum())
    lidar = lidar.with_column("score", s3).with_column("row_id", np.arange(len(s3)))
    # Cameras: the back three missing in a quarter of the samples.
    cams = world.cameras
    samples = np.array(lidar.sample_list(), dtype=object)
    no_back = set(samples[rng.random(len(samples)) < 0.25])
    drop = np.isin(cams.col("sample_token").astype(str), sorted(no_back)) & np.char.startswith(
        cams.col("camera").astype(str), "CAM_BACK"
    )
    cams = cams.filter(~drop)
    b2 = b2.filter(
        ~(
            np.isin(b2.col("sample_token").astype(str), sorted(no_back))
            & np.char.startswith(b2.col("camera").astype(str), "CAM_BACK")
        )
    )
    return lidar, b2, cams


BOX_COLUMNS = ("sample_token", "label", "score", "x", "y", "z", "length", "width", "height", "yaw")
CAM_COLUMNS = (
    "sample_token",
    "camera",
    "width",
    "height",
    "fx",
    "fy",
    "cx",
    "cy",
    "tx",
    "ty",
    "tz",
    "qw",
    "qx",
    "qy",
    "qz",
)
DET_COLUMNS = ("sample_token", "camera", "label", "score", "x1", "y1", "x2", "y2")


def compare(lidar, b2, cams):
    """(reference per row, lt3d kept, lt3d score, lt3d label) over the LiDAR rows."""
    expected = ref.fuse_tables(rows_of(lidar, BOX_COLUMNS), rows_of(cams, CAM_COLUMNS), rows_of(b2, DET_COLUMNS))
    result = LateFusion.from_preset("lt3d-lf-ijcv")(lidar, Evidence(boxes2d=b2, cameras=cams))
    out = result.table
    n = len(lidar)
    kept = np.zeros(n, bool)
    score = np.full(n, np.nan)
    label = np.full(n, None, dtype=object)
    rows = out.col("row_id").astype(np.int64)
    kept[rows], score[rows], label[rows] = True, out.col("score").astype(np.float64), out.col("label").astype(object)
    return expected, kept, score, label, result


@pytest.mark.parametrize("seed", [11, 12])
def test_preset_matches_the_release_reference(seed):
    lidar, b2, cams = perturbed_world(seed)
    expected, kept, score, label, result = compare(lidar, b2, cams)
    exp_kept = np.array([e["kept"] for e in expected])
    # Where the release's rule has no finite score >= 0 the preset writes 0.0 (its documented departure).
    exp_score = np.array([0.0 if e["branch"] == "rule_overflow" else e["score"] for e in expected])
    exp_label = np.array([e["label"] for e in expected], dtype=object)
    branch = np.array([e["branch"] for e in expected])
    assert np.array_equal(kept, exp_kept)  # the candidates (thresholds, rescue) are exact
    agree = ~exp_kept | ((label == exp_label) & np.isclose(score, exp_score, rtol=1e-4, atol=1e-4))
    counts = {b: int((branch == b).sum()) for b in np.unique(branch)}
    # Every branch occurs, with boxes enough to be checked.
    for b in ("fused", "relabelled", "down_weighted", "rescue_unmatched", "unseen", "dropped"):
        assert counts.get(b, 0) >= 10, counts
    assert agree.mean() >= 0.995, (agree.mean(), counts)
    for b in counts:
        assert agree[branch == b].mean() >= 0.95, (b, agree[branch == b].mean(), counts)
    # Boxes seen by two cameras occur, as do centre-inside-only and IoA-only matches (checked by
    # the reference's own scores on the fused boxes' best pairs in the hand-built tests below).
    totals = result.summaries[0].totals()
    assert totals["rescue_unmatched"] == counts["rescue_unmatched"]
    assert totals["dropped"] == counts["dropped"]


def test_scores_stay_finite_and_non_negative():
    lidar, b2, cams = perturbed_world(13)
    out = LateFusion.from_preset("lt3d-lf-ijcv")(lidar, Evidence(boxes2d=b2, cameras=cams)).table
    s = out.col("score").astype(np.float64)
    assert np.isfinite(s).all() and (s >= 0).all()
    assert (s > 1).any()  # the release's unclipped rule: c > 1 classes fuse above 1, as it writes them


# --- each branch by hand ---------------------------------------------------------------------


def hand_scene():
    """CAM_FRONT (yaw 0) and CAM_FRONT_LEFT (yaw 60 deg) at the origin. LiDAR rows:
    0 car 0.5 ahead, 2D car 0.8 on it (fused by the Bayesian rule);
    1 adult 0.6 ahead, 2D child 0.7 on it (relabelled child, score 0.7);
    2 child 0.4 ahead, 2D child 0.8 box shrunk to 0.3 of its size inside it (IoU < 0.3, IoA 1: matched;
      c = 1.512 makes a = 1.21 > 1 and the fused score > 1, written as the release writes it);
    3 stroller 0.3 ahead, 2D stroller 0.5 box three times its size around it (centre only: S 0.51);
    4 debris 0.06 ahead, no 2D box (rescue candidate, matched nowhere: 0.0);
    5 debris 0.10 (below debris' 0.15, above rescue 0.05) with a 2D debris 0.9 on it: rescued, fused;
    6 car 0.07 ahead (below car's 0.08, not a rescue class): dropped;
    7 motorcycle 0.09 (below the default 0.10): dropped;
    8 truck 0.5 ahead, no 2D box: down-weighted x 0.2;
    9 truck 0.5 behind: unseen, unchanged;
    10 car 0.6 at 30 deg, in both cameras: 2D car 0.3 in front, 0.9 in front-left (higher wins);
    11 emergency_vehicle 0.041, 2D emergency_vehicle 0.99: the rule's denominator < 0 -> 0.0;
    12 adult 0.5 ahead, 2D car on it (incompatible: not matched, down-weighted).
    """
    rows = [
        ("s0", "car", 20, 0, 1, 0.5, 4, 2, 1.5),
        ("s0", "adult", 12, 4, 1, 0.6, 0.6, 0.6, 1.7),
        ("s0", "child", 12, -4, 1, 0.4, 0.5, 0.5, 1.2),
        ("s0", "stroller", 14, 7, 1, 0.3),
        ("s0", "debris", 10, 1.5, 1, 0.06),
        ("s0", "debris", 16, -7, 1, 0.10),
        ("s0", "car", 25, 5, 1, 0.07),
        ("s0", "motorcycle", 25, -5, 1, 0.09),
        ("s0", "truck", 30, 8, 1, 0.5),
        ("s0", "truck", -20, 0, 1, 0.5),
        ("s0", "car", 17, 10, 1, 0.6),
        ("s0", "emergency_vehicle", 22, -9, 1, 0.041),
        ("s0", "adult", 9, -2, 1, 0.5, 0.6, 0.6, 1.7),
    ]
    front, _ = opencv_projection(rows, 0.0)
    left, _ = opencv_projection(rows, np.pi / 3)

    def scaled(b, k):
        cx, cy, hw, hh = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, (b[2] - b[0]) / 2 * k, (b[3] - b[1]) / 2 * k
        return cx - hw, cy - hh, cx + hw, cy + hh

    dets = [
        ("s0", "CAM_FRONT", "car", *front[0], 0.8),
        ("s0", "CAM_FRONT", "child", *front[1], 0.7),
        ("s0", "CAM_FRONT", "child", *scaled(front[2], 0.3), 0.8),
        ("s0", "CAM_FRONT", "stroller", *scaled(front[3], 3.0), 0.5),
        ("s0", "CAM_FRONT", "debris", *front[5], 0.9),
        ("s0", "CAM_FRONT", "car", *front[10], 0.3),
        ("s0", "CAM_FRONT_LEFT", "car", *left[10], 0.9),
        ("s0", "CAM_FRONT", "emergency_vehicle", *front[11], 0.99),
        ("s0", "CAM_FRONT", "car", *front[12], 0.9),
        ("s0", "CAM_FRONT", "car", 0, 0, 30, 30, 0.14),
    ]
    table2d = boxes2d([d[:7] for d in dets]).with_column("score", np.array([d[7] for d in dets]))
    cams = camera_rig([("s0", "CAM_FRONT", 0.0), ("s0", "CAM_FRONT_LEFT", np.pi / 3)])
    return boxes3d(rows), Evidence(boxes2d=table2d, cameras=cams), front, left


def bayes(c, s2, s3, p=0.1):
    a = c * s2
    num = a * s3 / p
    return num / (num + (1 - a) * (1 - s3) / (1 - p))


def test_every_branch_by_hand():
    lidar, evidence, front, left = hand_scene()
    assert np.isfinite(left[10]).all() and np.isfinite(front[10]).all()  # row 10 is in both cameras
    result = LateFusion.from_preset("lt3d-lf-ijcv")(lidar, evidence)
    out = result.table
    got = {int(k): (lab, float(s)) for k, lab, s in zip(out.col("keep_me"), out.col("label"), out.col("score"))}
    assert sorted(got) == [0, 1, 2, 3, 4, 5, 8, 9, 10, 11, 12]  # 6 and 7 dropped
    expected = {
        0: ("car", bayes(0.17, 0.8, 0.5)),
        1: ("child", 0.7),
        2: ("child", bayes(1.512, 0.8, 0.4)),
        3: ("stroller", bayes(1.35, 0.5, 0.3)),
        4: ("debris", 0.0),
        5: ("debris", bayes(0.52416, 0.9, 0.10)),
        8: ("truck", 0.5 * 0.2),
        9: ("truck", 0.5),
        10: ("car", bayes(0.17, 0.9, 0.6)),
        11: ("emergency_vehicle", 0.0),
        12: ("adult", 0.5 * 0.2),
    }
    for row, (lab, s) in expected.items():
        assert got[row][0] == lab and got[row][1] == pytest.approx(s, rel=1e-6, abs=1e-7), (row, got[row], s)
    # Row 2's fused score exceeds 1 and is finite; row 11's denominator is negative (a = 1.655, b = 0.041).
    assert got[2][1] > 1 and bayes(1.672, 0.99, 0.041) < 0
    camera = dict(zip(out.col("keep_me"), out.col("fusion_matched_camera")))
    assert camera[10] == "CAM_FRONT_LEFT" and camera[0] == "CAM_FRONT" and camera[8] is None
    totals = result.summaries[0].totals()
    assert totals == {
        "fused": 5,
        "relabelled": 1,
        "matched_unchanged": 0,
        "down_weighted": 2,
        "unseen": 1,
        "rule_overflow": 1,
        "rescue_unmatched": 1,
        "dropped": 2,
    }
    # The reference agrees on every row of the hand-built scene too.
    expected_ref = ref.fuse_tables(
        rows_of(lidar, BOX_COLUMNS), rows_of(evidence.cameras, CAM_COLUMNS), rows_of(evidence.boxes2d, DET_COLUMNS)
    )
    for row, e in enumerate(expected_ref):
        if e["branch"] == "rule_overflow":  # the release writes a negative score; the preset 0.0
            assert row == 11 and e["score"] < 0 and got[row] == ("emergency_vehicle", 0.0)
        elif row in got:
            assert e["label"] == got[row][0] and e["score"] == pytest.approx(got[row][1], rel=1e-4, abs=1e-4), row
        else:
            assert not e["kept"], row


def test_preset_numbers_are_the_release_configs():
    stage = LateFusion.from_preset("lt3d-lf-ijcv")
    cal = stage.active_calibration
    assert {k: v.c for k, v in cal.classes.items()} == ref.COEFF and {v.p for v in cal.classes.values()} == {ref.PRIOR}
    assert stage.min_lidar_score_per_class == ref.THRESH_3D and stage.min_lidar_score == ref.DEFAULT_3D_THRESH
    assert set(stage.rescue_classes) == ref.RESCUE and stage.rescue_min_score == ref.RESCUE_THRESH
    assert (
        stage.min_2d_score,
        stage.unmatched_factor,
        stage.relaxed_iou,
        stage.min_ioa_2d,
        stage.centre_inside_score,
    ) == (ref.SCORE_2D_THRESH, ref.UNMATCHED, ref.RELAXED_IOU, ref.IOA_DET, ref.CENTRE_SCORE)
    assert list(stage.camera_order) == ref.VIEWS and stage.compatible_labels == (("adult", "child"),)
    assert (stage.match_mode, stage.relabel, stage.clip_probabilities, stage.rescue_unmatched_factor) == (
        "class_relaxed",
        "always",
        False,
        0.0,
    )


def test_options_are_fields_that_ablate():
    lidar, evidence, _, _ = hand_scene()
    ijcv = LateFusion.from_preset("lt3d-lf-ijcv")
    from dataclasses import replace

    # Without the adult -> child relaxation row 1 is not matched (down-weighted adult).
    out = replace(ijcv, compatible_labels=())(lidar, evidence).table
    row1 = out.filter(out.col("keep_me") == 1)
    assert row1.col("label")[0] == "adult" and row1.col("score")[0] == pytest.approx(0.6 * 0.2)
    # Without rescue, row 4 and 5 are dropped.
    out = replace(ijcv, rescue_classes=())(lidar, evidence).table
    assert not set(out.col("keep_me").tolist()) & {4, 5}
    # Clipped probabilities: no overflow, row 11 fused near 1.
    out = replace(ijcv, clip_probabilities=True)(lidar, evidence).table
    assert out.filter(out.col("keep_me") == 11).col("score")[0] > 0.5
    # Centre test off: the stroller (centre-only) is not matched.
    out = replace(ijcv, centre_inside_score=None)(lidar, evidence).table
    assert out.filter(out.col("keep_me") == 3).col("score")[0] == pytest.approx(0.3 * 0.2)
    with pytest.raises(LT3DError, match="rescue_classes names class"):
        replace(ijcv, rescue_classes=("unicorn",))
    with pytest.raises(LT3DError, match="match_mode must be one of"):
        replace(ijcv, match_mode="closest")
    with pytest.raises(LT3DError, match=r"min_lidar_score_per_class\['car'\]=1.5"):
        replace(ijcv, min_lidar_score_per_class={"car": 1.5})


def test_cli_preset_and_stage_spec(tmp_path, run_cli):
    import pyarrow.parquet as pq

    from lt3d.tables import write_parquet

    lidar, evidence, _, _ = hand_scene()
    for name, table in (("lidar", lidar), ("b2", evidence.boxes2d), ("cams", evidence.cameras)):
        write_parquet(table, tmp_path / f"{name}.parquet")
    args = (
        "--lidar",
        tmp_path / "lidar.parquet",
        "--boxes2d",
        tmp_path / "b2.parquet",
        "--cameras",
        tmp_path / "cams.parquet",
    )
    code, out, err = run_cli("latefuse", *args, "--preset", "lt3d-lf-ijcv", "-o", tmp_path / "out.parquet")
    assert code == 0, err
    assert "rule_overflow" in out and "rescue_unmatched" in out and "tuned on real nuScenes val" in err
    fused = pq.read_table(tmp_path / "out.parquet")
    assert sorted(fused.column("keep_me").to_pylist()) == [0, 1, 2, 3, 4, 5, 8, 9, 10, 11, 12]  # extra columns survive
    code, _, err = run_cli("run", *args, "--stage", "latefusion:preset=lt3d-lf-ijcv", "-o", tmp_path / "run.parquet")
    assert code == 0, err
    assert pq.read_table(tmp_path / "run.parquet").column("score").to_pylist() == fused.column("score").to_pylist()
    # Ablations from the stage spec: no rescue, no adult -> child.
    code, _, err = run_cli(
        "run",
        *args,
        "--stage",
        "latefusion:preset=lt3d-lf-ijcv,rescue=,compatible=",
        "-o",
        tmp_path / "ablated.parquet",
    )
    assert code == 0, err
    ablated = pq.read_table(tmp_path / "ablated.parquet").to_pylist()
    kept = {r["keep_me"]: r for r in ablated}
    assert 4 not in kept and 5 not in kept and kept[1]["label"] == "adult"
    toml = tmp_path / "ijcv.toml"
    toml.write_text(
        '[[stage]]\ntype = "latefusion"\npreset = "lt3d-lf-ijcv"\ncompatible_labels = [["adult", "child"]]\n'
        "min_lidar_score_per_class = {car = 0.45}\n"
    )
    code, _, err = run_cli("run", *args, "--pipeline", toml, "-o", tmp_path / "toml.parquet")
    assert code == 0, err
    rows = {r["keep_me"]: r for r in pq.read_table(tmp_path / "toml.parquet").to_pylist()}
    assert 0 in rows and 10 in rows and 1 in rows and rows[1]["label"] == "child"  # cars 0.5 and 0.6 > 0.45
    toml.write_text(
        '[[stage]]\ntype = "latefusion"\npreset = "lt3d-lf-ijcv"\nmin_lidar_score_per_class = {car = 0.55}\n'
    )
    code, _, err = run_cli("run", *args, "--pipeline", toml, "-o", tmp_path / "toml2.parquet")
    assert code == 0, err
    assert {r["keep_me"] for r in pq.read_table(tmp_path / "toml2.parquet").to_pylist()} & {0, 10} == {10}
    # The same per-class threshold as text in a stage spec (class=score pairs, as radius_per_class).
    code, _, err = run_cli(
        "run",
        *args,
        "--stage",
        "latefusion:preset=lt3d-lf-ijcv,min_lidar_score_per_class=car=0.55",
        "-o",
        tmp_path / "text.parquet",
    )
    assert code == 0, err
    assert (
        pq.read_table(tmp_path / "text.parquet").column("score").to_pylist()
        == pq.read_table(tmp_path / "toml2.parquet").column("score").to_pylist()
    )
    code, _, err = run_cli(
        "run", *args, "--stage", "latefusion:preset=lt3d-lf-ijcv,compatible=adult", "-o", tmp_path / "bad.parquet"
    )
    assert code != 0 and "compatible_labels are LiDAR>2D label pairs" in err and not (tmp_path / "bad.parquet").exists()


@pytest.mark.slow
def test_calibration_of_the_rule_on_one_split_guards_the_other(tmp_path):
    """C and the per-class LiDAR thresholds fitted on one split (as the release tuned them on the
    split it reports, here a held-out one): each fitted class's AP there is at least its start's; the
    file keeps the rule and thresholds; fusing that split again is refused; the other is fused.
    """
    from test_latefusion import split_world

    from lt3d.eval import evaluate
    from lt3d.fusion.calibration import Calibration
    from lt3d.fusion.calibration_fit import fit_coordinate, fit_thresholds

    _, ((l_a, b_a, c_a, gt_a, f_a, r_a), (l_b, b_b, c_b, _, _, _)) = split_world(60)
    ev_a, ev_b = Evidence(boxes2d=b_a, cameras=c_a), Evidence(boxes2d=b_b, cameras=c_b)
    stage = LateFusion.from_preset("lt3d-lf-ijcv")
    fitted_c = fit_coordinate(stage, l_a, ev_a, gt_a, f_a, r_a)
    moved = []
    fitted = fit_thresholds(
        LateFusion.from_preset("lt3d-lf-ijcv", calibration=fitted_c),
        l_a,
        ev_a,
        gt_a,
        f_a,
        r_a,
        progress=lambda cls, t0, t1: moved.append((cls, t0, t1)),
    )
    assert fitted.rule == "lt3d-lf-ijcv" and fitted.method == "coordinate"
    assert set(fitted.samples) == set(l_a.sample_list()) and moved and any(t0 != t1 for _, t0, t1 in moved)
    assert all(0.01 <= t <= 0.5 for t in fitted.lidar_thresholds.values())
    start = LateFusion.from_preset("lt3d-lf-ijcv", calibration=fitted_c, allow_calibration_overlap=True)
    tuned = LateFusion.from_calibration(fitted, allow_calibration_overlap=True)
    assert tuned.min_lidar_score_per_class == fitted.lidar_thresholds and tuned.match_mode == "class_relaxed"

    def ap(stage):
        fused = stage(l_a, ev_a).table
        return evaluate(gt_a, fused, "nuscenes-lt3d", frames=f_a, bike_racks=r_a, allow_train_overlap=True).summary[
            "mean_dist_aps"
        ]

    ap_start, ap_tuned = ap(start), ap(tuned)
    for cls, t0, t1 in moved:
        if t0 != t1:
            assert ap_tuned[cls] > ap_start[cls] - 1e-9, (cls, t0, t1)
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(fitted.to_json()))
    loaded = Calibration.read(path)
    assert loaded == fitted and loaded.rule == "lt3d-lf-ijcv"
    with pytest.raises(LT3DError, match="were used to fit the calibration"):
        LateFusion.from_calibration(loaded)(l_a, ev_a)
    out = LateFusion.from_calibration(loaded)(l_b, ev_b).table
    assert len(out) > 0 and out.provenance[-1]["parameters"]["calibration"]["rule"] == "lt3d-lf-ijcv"
    spec = json.loads(path.read_text())
    spec["lidar_thresholds"]["car"] = 1.5
    path.write_text(json.dumps(spec))
    with pytest.raises(LT3DError, match=r"calib.json: calibration: class car: LiDAR threshold must be in \[0, 1\)"):
        Calibration.read(path)


@pytest.mark.slow
def test_cli_calibrate_the_ijcv_rule_then_fuse(tmp_path, run_cli):
    from test_latefusion import split_world, write_split_world

    files = write_split_world(tmp_path, split_world(40)[1], ("val", "test"))
    paths = {name: ("--lidar", f["lidar"], "--boxes2d", f["b2d"], "--cameras", f["cams"]) for name, f in files.items()}
    code, out, err = run_cli(
        "calibrate",
        *paths["val"],
        "--gt",
        tmp_path / "val_gt",
        "--preset",
        "lt3d-lf-ijcv",
        "-o",
        tmp_path / "ijcv.json",
    )
    assert code == 0, err
    assert "c fitted and LiDAR thresholds for" in out and "LiDAR threshold 0.08 ->" in out
    spec = json.loads((tmp_path / "ijcv.json").read_text())
    assert spec["rule"] == "lt3d-lf-ijcv" and spec["lidar_thresholds"] and spec["num_samples"] == 20
    code, out, err = run_cli(
        "latefuse", *paths["test"], "--calibration", tmp_path / "ijcv.json", "-o", tmp_path / "fused.parquet"
    )
    assert code == 0, err
    assert "rescue_unmatched" in out  # the IJCV rule came with its calibration
    code, _, err = run_cli(
        "latefuse", *paths["val"], "--calibration", tmp_path / "ijcv.json", "-o", tmp_path / "refused.parquet"
    )
    assert code != 0 and "were used to fit the calibration" in err and not (tmp_path / "refused.parquet").exists()

"""The fusion stages and late-fusion calibration: evidence of other samples
and hand-edited calibrations are refused in one line instead of giving silently wrong scores.
"""

from __future__ import annotations

import json

import pytest

from lt3d.errors import LT3DError
from lt3d.fusion import Calibration, Evidence, Filter, LateFusion, Rescore
from lt3d.tables.provenance import samples_digest


@pytest.fixture(scope="module")
def halves():
    """Two splits of a simulated world; every table declares its split's samples, as the tables
    detect and gt write do.
    """
    from dataclasses import replace

    from test_latefusion import split_world

    _, parts = split_world(40)
    out = []
    for part in parts:
        tokens = tuple(part[4].col("sample_token"))  # the split's frames
        out.append(tuple(t if t is None else replace(t, samples=tokens) for t in part))
    return out


def test_evidence_of_another_split_is_refused(halves):
    (l_a, b_a, c_a, *_), (l_b, b_b, c_b, *_) = halves
    with pytest.raises(LT3DError, match=r"stage 'latefusion': the 2D boxes cover 0 of the LiDAR table's 20 samples"):
        LateFusion.from_preset("lt3d-lf")(l_a, Evidence(boxes2d=b_b, cameras=c_a))
    with pytest.raises(LT3DError, match=r"stage 'latefusion': the cameras cover 0 of the LiDAR table's 20 samples"):
        LateFusion.from_preset("lt3d-lf")(l_a, Evidence(boxes2d=b_a, cameras=c_b))
    with pytest.raises(LT3DError, match=r"stage 'rescore': the 2D boxes cover 0 of"):
        Rescore()(l_a, Evidence(boxes2d=b_b, cameras=c_a))
    with pytest.raises(LT3DError, match=r"stage 'filter': the RGB detections cover 0 of"):
        Filter()(l_a, Evidence(rgb=l_b))
    # The same split's evidence is accepted (every sample covered).
    assert len(LateFusion.from_preset("lt3d-lf")(l_a, Evidence(boxes2d=b_a, cameras=c_a)).table)


def test_calibrate_with_evidence_of_another_split_is_refused(halves):
    from lt3d.fusion.calibration_fit import fit_coordinate

    (l_a, b_a, c_a, gt_a, f_a, r_a), (_, b_b, c_b, *_) = halves
    with pytest.raises(LT3DError, match="the cameras cover 0 of the LiDAR table's 20 samples"):
        fit_coordinate(LateFusion.from_preset("lt3d-lf"), l_a, Evidence(boxes2d=b_b, cameras=c_b), gt_a, f_a, r_a)


def _calibration_file(tmp_path, edit):
    cal = Calibration.from_preset("lt3d-lf")
    samples = ("s0", "s1")
    spec = Calibration(cal.taxonomy, cal.classes, "coordinate", samples, samples_digest(samples)).to_json()
    edit(spec)
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(spec))
    return path


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda s: s["classes"]["car"].update(platt_3d=[1.0, float("nan")]),
            "class car: platt_3d must be two finite numbers",
        ),
        (lambda s: s["classes"]["car"].update(platt_2d=[1.0]), "class car: platt_2d must be two finite numbers"),
        (lambda s: s.update(samples=[], samples_sha256=""), "a 'coordinate' calibration that records no samples"),
    ],
)
def test_hand_edited_calibrations_fail_closed(tmp_path, edit, message):
    path = _calibration_file(tmp_path, edit)
    with pytest.raises(LT3DError, match=message):
        Calibration.read(path)


def test_score_thresholds_out_of_range_are_refused(run_cli, tmp_path):
    with pytest.raises(LT3DError, match=r"invalid min_2d_score=2.0 .*score thresholds in \[0, 1\)"):
        LateFusion.from_preset("lt3d-lf", min_2d_score=2.0)
    code, _, err = run_cli(
        "latefuse",
        "--lidar",
        tmp_path / "x.parquet",
        "--boxes2d",
        tmp_path / "b.parquet",
        "--cameras",
        tmp_path / "c.parquet",
        "--preset",
        "lt3d-lf",
        "--min-2d-score",
        2,
    )
    assert code == 1 and "invalid min_2d_score=2.0" in err and len(err.strip().splitlines()) == 1


def test_camera_frames_are_declared_and_checked_by_geometry_when_not(halves):
    """The cameras table carried no frame, so ego-frame boxes rescored with camera-to-global poses
    were all down-weighted, exit 0. Cameras now declare their frame; a table that declares none
    is checked by where the boxes lie.
    """
    from dataclasses import replace

    import numpy as np

    from lt3d.tables.schema import Frame

    (lidar, b2d, cams, _, frames, _), _ = halves
    assert cams.frame is Frame.GLOBAL
    ego = lidar  # the same boxes moved near the origin, as an ego-frame table holds them
    tokens = frames.col("sample_token")
    ego_x = dict(zip(tokens, frames.col("ego_x"))), dict(zip(tokens, frames.col("ego_y")))
    sample = lidar.col("sample_token")
    ego = ego.with_column("x", lidar.col("x") - np.array([ego_x[0][t] for t in sample]))
    ego = ego.with_column("y", lidar.col("y") - np.array([ego_x[1][t] for t in sample]))
    with pytest.raises(LT3DError, match="frame"):
        Rescore()(replace(ego, frame=Frame.EGO), Evidence(boxes2d=b2d, cameras=cams))
    undeclared = replace(cams, frame=None)
    for stage in (Rescore(), LateFusion.from_preset("lt3d-lf")):
        with pytest.raises(LT3DError, match=r"km \(median\) from their samples' cameras.*look like different frames"):
            stage(replace(ego, frame=None), Evidence(boxes2d=b2d, cameras=undeclared))
    assert len(Rescore()(lidar, Evidence(boxes2d=b2d, cameras=undeclared)).table) == len(lidar)  # global: fine

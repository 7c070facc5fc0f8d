"""What NDS measures beyond mAP: the LiDAR detectors' velocity and the attributes they name."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lt3d.detectors.ops.attributes import speed_attributes


def test_speed_attributes_follow_the_nuscenes_result_writers():
    """Hand-written expectations, after mmdet3d's CenterPoint result formatting (0.2 m/s)."""
    labels = [
        "car",
        "car",
        "bus",
        "bus",
        "bicycle",
        "motorcycle",
        "adult",
        "child",
        "pedestrian",
        "traffic_cone",
        "stroller",
        "emergency_vehicle",
        "truck",
    ]
    vx = [5.0, 0.1, 3.0, 0.0, 0.0, 2.0, 1.0, 0.0, 0.15, 9.0, 1.0, np.nan, 0.15]
    vy = [0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.15, 0.0, 0.0, np.nan, 0.15]
    expected = [
        "vehicle.moving",
        "vehicle.parked",
        "vehicle.moving",
        "vehicle.stopped",
        "cycle.without_rider",
        "cycle.with_rider",
        "pedestrian.moving",
        "pedestrian.standing",
        "pedestrian.moving",
        "",
        "",
        "vehicle.parked",
        "vehicle.moving",
    ]
    assert list(speed_attributes(np.array(labels, dtype=object), vx, vy, "nuscenes-lt3d")) == expected
    assert speed_attributes(np.array(["REGULAR_VEHICLE"], dtype=object), [1.0], [0.0], "av2") is None


def test_detect_writes_attributes_from_the_predicted_speed(trained, world, tmp_path, run_cli):
    from lt3d.tables import read_parquet

    out = tmp_path / "cp.parquet"
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        trained / "last.pt",
        "--dataroot",
        world,
        "--split",
        "val",
        "-o",
        out,
        "--workers",
        0,
    )
    assert code == 0, err
    table = read_parquet(out)
    attribute = table.col("attribute")
    speed = np.hypot(table.col("vx"), table.col("vy"))
    vehicles = np.isin(table.col("label").astype(str), ["car", "truck", "trailer", "bus", "construction_vehicle"])
    assert len(table) and set(attribute[vehicles]) <= {"vehicle.moving", "vehicle.parked", "vehicle.stopped"}
    moving = vehicles & (speed > 0.2)
    assert (attribute[moving] == "vehicle.moving").all()


@pytest.mark.train
def test_centerpoint_learns_the_speed_of_a_few_moving_objects(overfit_centerpoint):
    """Overfit two frames (3 sweeps each) with the tiny preset's velocity settings: at the centres
    of the moving GT objects (> 1 m/s) the predicted BEV velocity is within 0.3 m/s (median).
    """
    from lt3d.detectors.centerpoint import box_code_at_targets, centerpoint_presets

    tiny = centerpoint_presets()["tiny"]
    assert tiny.velocity_weight == 1.0 and tiny.backbone.lag_scale == 10.0
    model, _, batch = overfit_centerpoint
    assert model.cfg.velocity_weight == 1.0 and model.encoder.pillars.lag_scale == 10.0
    with torch.no_grad():
        out = model(batch["points"], batch["batch_index"], batch["batch_size"])
    pred = box_code_at_targets(out, batch).numpy()[..., 8:10]
    target = batch["code"].numpy()[..., 8:10]
    known = batch["code_weight"].numpy()[..., 8] > 0
    moving = known & (np.hypot(*np.moveaxis(target, -1, 0)) > 1.0)
    assert moving.sum() >= 5
    err = np.hypot(*np.moveaxis(pred - target, -1, 0))[moving]
    assert np.median(err) < 0.3, np.sort(err)


def test_velocity_gate_targets_by_hand():
    """With ``velocity_gate_mps`` the targets mark moving objects (speed above the gate), weight
    the classifier on objects of known velocity, and regress velocity on moving objects only.
    """
    from lt3d.detectors.centerpoint import CenterCoder, CenterTargets

    targets = CenterTargets(
        CenterCoder((-10.0, -10.0), 1.0),
        (20, 20),
        np.array([[0], [1]]),
        np.array([0, 0]),
        2,
        max_objects=8,
        velocity_weight=1.0,
        velocity_gate_mps=0.5,
    )
    boxes = np.array(
        [
            [1, 2, 0, 4, 2, 1.5, 0.3, 5.0, 0.0],  # moving, 5 m/s
            [-3, 1, 0, 4, 2, 1.5, 0.3, 0.3, 0.3],  # 0.42 m/s: static under a 0.5 m/s gate
            [5, -5, 0, 1, 1, 1, 0, np.nan, np.nan],
        ],  # unknown velocity: no weight at all
        dtype=np.float32,
    )
    t = targets(boxes, np.array([0, 0, 1]))
    np.testing.assert_array_equal(t["moving"][:4], [1, 0, 0, 0])
    np.testing.assert_array_equal(t["moving_weight"][:4], [1, 1, 0, 0])
    np.testing.assert_array_equal(t["code_weight"][:4, 8:], [[1, 1], [0, 0], [0, 0], [0, 0]])
    np.testing.assert_array_equal(t["code_weight"][:3, :8], np.ones((3, 8)))


def test_velocity_gate_zeroes_the_velocity_of_centres_called_static():
    """Decoding with a gate: a centre whose moving logit is negative reports velocity 0, one whose
    logit is positive reports the regressed velocity (hand-made head outputs).
    """
    from dataclasses import replace

    from lt3d.detectors.centerpoint import CenterPoint, centerpoint_presets
    from lt3d.detectors.ops.pillars import PillarGrid
    from lt3d.taxonomy import load_taxonomy

    cfg = replace(
        centerpoint_presets()["tiny"],
        grid=PillarGrid(range_m=(-12.8, -12.8, -5.0, 12.8, 12.8, 3.0), pillar_m=0.8),
        velocity_gate_mps=0.5,
        score_threshold=0.5,
    )
    model = CenterPoint(cfg, load_taxonomy("nuscenes-lt3d")).eval()
    k, (h, w) = len(model.space.names), model.size_hw
    heatmap = torch.full((1, k, h, w), -20.0)
    heatmap[0, 0, 3, 3] = heatmap[0, 0, 10, 10] = 5.0  # two cars
    box = torch.zeros(1, 1, 10, h, w)
    box[0, 0, 3:6] = 0.5  # log sizes
    box[0, 0, 7] = 1.0  # cos yaw
    box[0, 0, 8] = 4.0  # vx 4 m/s everywhere
    motion = torch.full((1, 1, 1, h, w), -3.0)
    motion[0, 0, 0, 10, 10] = 3.0  # only the second car moves
    (det,) = model.detect({"heatmap": heatmap, "box": box, "motion": motion})
    assert len(det.scores) == 2
    by_x = det.boxes[np.argsort(det.boxes[:, 0])]
    np.testing.assert_allclose(by_x[:, 7], [0.0, 4.0], atol=1e-6)

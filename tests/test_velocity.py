"""What NDS measures beyond mAP: the LiDAR detectors' velocity and the attributes they name."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lt3d.detectors.ops.attributes import speed_attributes


def test_speed_attributes_follow_the_nuscenes_result_writers():
    """Hand-written expectations, after mmdet3d's CenterPoint result formatting (0.2 m/s)."""
    labels = ["car", "car", "bus", "bus", "bicycle", "motorcycle", "adult", "child", "pedestrian", "traffic_cone",
              "stroller", "emergency_vehicle", "truck"]
    vx = [5.0, 0.1, 3.0, 0.0, 0.0, 2.0, 1.0, 0.0, 0.15, 9.0, 1.0, np.nan, 0.15]
    vy = [0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.15, 0.0, 0.0, np.nan, 0.15]
    expected = ["vehicle.moving", "vehicle.parked", "vehicle.moving", "vehicle.stopped", "cycle.without_rider",
                "cycle.with_rider", "pedestrian.moving", "pedestrian.standing", "pedestrian.moving", "",
                "", "vehicle.parked", "vehicle.moving"]
    assert list(speed_attributes(np.array(labels, dtype=object), vx, vy, "nuscenes-lt3d")) == expected
    assert speed_attributes(np.array(["REGULAR_VEHICLE"], dtype=object), [1.0], [0.0], "av2") is None


def test_detect_writes_attributes_from_the_predicted_speed(trained, world, tmp_path, run_cli):
    from lt3d.tables import read_parquet

    out = tmp_path / "cp.parquet"
    code, _, err = run_cli("detect", "centerpoint", "--checkpoint", trained / "last.pt", "--dataroot", world,
                           "--split", "val", "-o", out, "--workers", 0)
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
    of the moving GT objects (> 1 m/s) the predicted BEV velocity is within 0.3 m/s (median)."""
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

"""The real nuScenes keyframe (../shared) converts to a global-frame Boxes3D table."""

import json

import numpy as np

from lt3d.data.mmdet3d_infos import read_infos


def test_real_keyframe_gt_in_global_frame(nusc_infos):
    tables = read_infos(nusc_infos)
    # 69 annotated boxes; one (label -1) is outside the 10 detection classes and is dropped.
    assert len(tables.gt) + tables.dropped_unlabelled == 69 and tables.dropped_unlabelled == 1
    assert tables.gt.frame.value == "global"
    counts = dict(zip(*np.unique(tables.gt.col("label").astype(str), return_counts=True)))
    assert counts == {"pedestrian": 30, "barrier": 22, "car": 8, "traffic_cone": 3, "truck": 2, "bicycle": 1,
                      "bus": 1, "construction_vehicle": 1}
    info = json.loads(nusc_infos.read_text())["data_list"][0]
    # Box 0 by hand: lidar (18.414, 59.516, 0.770) -> ego: lidar2ego = [R|t]; ego -> global.
    lidar2ego = np.array(info["lidar_points"]["lidar2ego"])
    ego2global = np.array(info["ego2global"])
    x, y, z = info["instances"][0]["bbox_3d"][:3]
    ego = lidar2ego[:3, :3] @ [x, y, z] + lidar2ego[:3, 3]
    assert np.allclose(ego, [0.9437 + 0.0020 * x + 0.9997 * y + 0.0242 * z, -1.0000 * x + 0.0022 * y - 0.0058 * z,
                             1.8402 - 0.0059 * x - 0.0242 * y + 0.9997 * z], atol=0.01)
    glob = ego2global[:3, :3] @ ego + ego2global[:3, 3]
    np.testing.assert_allclose([tables.gt.col(c)[0] for c in "xyz"], glob, atol=1e-9)
    np.testing.assert_allclose([tables.gt.col(c)[0] for c in "xyz"], [373.2560, 1130.4190, 0.8000], atol=1e-3)
    # Heading: lidar yaw 3.1241 about lidar z; lidar x points to ego -y, ego yaw -1.923 rad w.r.t. global x ...
    # so global yaw = 3.1241 - pi/2 (lidar->ego) + atan2(R10, R00) of ego2global.
    ego_yaw = np.arctan2(ego2global[1, 0], ego2global[0, 0])
    expected = np.angle(np.exp(1j * (3.124135975233448 - np.pi / 2 + ego_yaw)))
    assert abs(np.angle(np.exp(1j * (tables.gt.col("yaw")[0] - expected)))) < 0.01
    # nuScenes size order: length 0.669 along the heading, width 0.621.
    assert tables.gt.col("length")[0] == np.float32(0.669) and tables.gt.col("width")[0] == np.float32(0.621)
    assert len(tables.cameras) == 6 and len(tables.frames) == 1


def test_gt_command_on_real_infos(nusc_infos, run_cli, tmp_path):
    code, out, err = run_cli("gt", "--infos", nusc_infos, "-o", tmp_path / "gt")
    assert code == 0, err
    assert "1 box(es) outside the 10 detection classes were dropped" in out and "68 GT boxes" in out
    code, out, err = run_cli("info", tmp_path / "gt" / "gt.parquet")
    assert code == 0 and "rows      68" in out and "frame     global" in out

"""Fusion stages: filter vs a brute-force reference (hypothesis), rescore branches, pipelines,
and the projection of the real nuScenes keyframe's boxes against its stored 2D boxes.
"""

import json
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from lt3d.errors import LT3DError
from lt3d.fusion import Evidence, Filter, Pipeline, Rescore
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import table_from_columns

CLASSES = ("car", "child", "stroller", "adult")


def boxes3d(rows, frame=Frame.GLOBAL, camera=None):
    """rows: (sample, label, x, y, z, score[, length, width, height, yaw])."""
    n = len(rows)
    get = lambda i, default: np.array([r[i] if len(r) > i else default for r in rows], dtype=float)  # noqa: E731
    cols = {
        "sample_token": np.array([r[0] for r in rows], dtype=object),
        "label": np.array([r[1] for r in rows], dtype=object),
        "x": get(2, 0),
        "y": get(3, 0),
        "z": get(4, 0),
        "score": get(5, 0.5),
        "length": get(6, 1.0),
        "width": get(7, 1.0),
        "height": get(8, 1.0),
        "yaw": get(9, 0.0),
        "vx": np.zeros(n),
        "vy": np.zeros(n),
        "keep_me": np.arange(n),
    }
    if camera is not None:
        cols["camera"] = np.array([camera] * n, dtype=object)
    return table_from_columns(cols, TableKind.BOXES3D, frame=frame, taxonomy="nuscenes-lt3d")


row_strategy = st.tuples(
    st.sampled_from(["s0", "s1", "s2"]),
    st.sampled_from(CLASSES),
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(-2, 2),
    st.floats(0, 1, width=32),
)


def brute_force_keep(lidar_rows, rgb_rows, radius, classes=None, agnostic=False, use_3d=False, min_score=0.0):
    keep = []
    for s, c, x, y, z, _ in lidar_rows:
        if classes is not None and c not in classes:
            keep.append(True)
            continue
        best = np.inf
        for s2, c2, x2, y2, z2, score in rgb_rows:
            if s2 != s or (not agnostic and c2 != c) or score < min_score:
                continue
            d = np.sqrt((x - x2) ** 2 + (y - y2) ** 2 + ((z - z2) ** 2 if use_3d else 0))
            best = min(best, d)
        keep.append(best < radius)
    return np.array(keep, dtype=bool)


@given(
    st.lists(row_strategy, max_size=25),
    st.lists(row_strategy, max_size=25),
    st.floats(0, 30),
    st.booleans(),
    st.booleans(),
    st.sampled_from([None, ("child", "stroller")]),
    st.floats(0, 0.5, width=32),
)
def test_filter_equals_brute_force(lidar_rows, rgb_rows, radius, agnostic, ego, classes, min_score):
    frame = Frame.EGO if ego else Frame.GLOBAL
    lidar, rgb = boxes3d(lidar_rows, frame), boxes3d(rgb_rows, frame)
    stage = Filter(radius_m=radius, class_agnostic=agnostic, classes=classes, min_rgb_score=min_score)
    result = stage(lidar, Evidence(rgb=rgb))
    expected = brute_force_keep(lidar_rows, rgb_rows, radius, classes, agnostic, ego, min_score)
    np.testing.assert_array_equal(result.table.col("keep_me"), np.flatnonzero(expected))
    assert result.table.columns == lidar.columns  # same columns, extra ones kept
    assert result.summaries[0].totals().get("kept", 0) == expected.sum()


@given(
    st.lists(row_strategy, min_size=1, max_size=25),
    st.lists(row_strategy, max_size=25),
    st.lists(st.floats(0, 40), min_size=2, max_size=5),
)
def test_filter_is_monotone_in_radius_and_inf_keeps_classes_with_rgb(lidar_rows, rgb_rows, radii):
    lidar, rgb = boxes3d(lidar_rows), boxes3d(rgb_rows)
    kept = [set(Filter(radius_m=r)(lidar, Evidence(rgb=rgb)).table.col("keep_me")) for r in sorted(radii)]
    assert all(a <= b for a, b in zip(kept, kept[1:]))
    inf_kept = set(Filter(radius_m=np.inf)(lidar, Evidence(rgb=rgb)).table.col("keep_me"))
    has_rgb = {(s, c) for s, c, *_ in rgb_rows}
    assert inf_kept == {i for i, (s, c, *_) in enumerate(lidar_rows) if (s, c) in has_rgb}
    aware = set(Filter(radius_m=radii[0])(lidar, Evidence(rgb=rgb)).table.col("keep_me"))
    agnostic = set(Filter(radius_m=radii[0], class_agnostic=True)(lidar, Evidence(rgb=rgb)).table.col("keep_me"))
    assert aware <= agnostic


def test_filter_per_class_radius_presets_and_empty_rgb():
    lidar = boxes3d([("s0", "child", 0, 0, 0, 0.9), ("s0", "car", 0, 0, 0, 0.8), ("s0", "stroller", 0, 0, 0, 0.7)])
    rgb = boxes3d([("s0", "child", 3, 0, 0, 0.9), ("s0", "stroller", 3, 0, 0, 0.9)])
    out = Filter(radius_m=2, radius_per_class_m={"child": 4})(lidar, Evidence(rgb=rgb)).table
    assert list(out.col("label")) == ["child"]  # car has no RGB box; stroller at 3 m > 2 m
    preset = Filter.from_preset("nuscenes-lt3d")
    assert preset.radius_m == 8 and "car" not in preset.classes and len(preset.classes) == 14
    out = preset(lidar, Evidence(rgb=rgb)).table
    assert list(out.col("label")) == ["child", "car", "stroller"]  # car passes through the preset
    assert Filter.from_preset("nuscenes-lt3d", radius_m=1.0).radius_m == 1.0
    empty = rgb.filter(np.zeros(len(rgb), bool))
    assert len(Filter(radius_m=5)(lidar, Evidence(rgb=empty)).table) == 0
    assert len(preset(lidar, Evidence(rgb=empty)).table) == 1  # only the pass-through car
    assert len(Filter()(lidar.filter(np.zeros(3, bool)), Evidence(rgb=rgb)).table) == 0


def test_filter_radius_is_strict():
    """protocol.md §5 / the reference's KD-tree query: an RGB box exactly at the radius does not count."""
    lidar = boxes3d([("s0", "child", 0, 0, 0, 0.9), ("s1", "child", 0, 0, 0, 0.9)])
    rgb = boxes3d([("s0", "child", 3, 0, 0, 0.9), ("s1", "child", 0, 4, 0, 0.9)])  # 3 m and 4 m, exact in float
    assert list(Filter(radius_m=3.0)(lidar, Evidence(rgb=rgb)).table.col("sample_token")) == []
    assert list(Filter(radius_m=np.nextafter(3.0, 4.0))(lidar, Evidence(rgb=rgb)).table.col("sample_token")) == ["s0"]
    assert list(
        Filter(radius_m=4.0, radius_per_class_m={"child": 4.0})(lidar, Evidence(rgb=rgb)).table.col("sample_token")
    ) == ["s0"]


def test_filter_needs_rgb_evidence_and_keeps_inputs_untouched():
    lidar = boxes3d([("s0", "child", 0, 0, 0, 0.9)])
    with pytest.raises(LT3DError, match="needs `rgb`"):
        Filter()(lidar, Evidence())
    before = lidar.data
    Filter(radius_m=1)(lidar, Evidence(rgb=lidar))
    assert lidar.data.equals(before)


# --- rescore -----------------------------------------------------------------------------------


def camera_rig(cams):
    """cams: (sample, camera, yaw of the optical axis about +z). Cameras at the origin, 1 m up."""
    rows = []
    for sample, cam, yaw in cams:
        # OpenCV camera: z forward (along yaw), x right, y down.
        fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        down = np.array([0.0, 0.0, -1.0])
        rot = np.stack([right, down, fwd], axis=1)
        from lt3d.geometry import matrix_to_quat

        q = matrix_to_quat(rot[None])[0]
        rows.append(
            {
                "sample_token": sample,
                "camera": cam,
                "width": 1600,
                "height": 900,
                "fx": 500.0,
                "fy": 500.0,
                "cx": 800.0,
                "cy": 450.0,
                "tx": 0.0,
                "ty": 0.0,
                "tz": 1.0,
                "qw": q[0],
                "qx": q[1],
                "qy": q[2],
                "qz": q[3],
            }
        )
    cols = {k: [r[k] for r in rows] for k in rows[0]}
    return table_from_columns(cols, TableKind.CAMERAS)


def boxes2d(rows):
    cols = {
        "sample_token": [r[0] for r in rows],
        "camera": [r[1] for r in rows],
        "label": [r[2] for r in rows],
        "score": [0.9] * len(rows),
        "x1": [r[3] for r in rows],
        "y1": [r[4] for r in rows],
        "x2": [r[5] for r in rows],
        "y2": [r[6] for r in rows],
    }
    return table_from_columns(cols, TableKind.BOXES2D, taxonomy="nuscenes-lt3d")


def opencv_projection(rows, cam_yaw):
    """Image boxes of ``boxes3d`` rows (yaw 0, wholly in front of the camera) in a ``camera_rig``
    camera, by ``cv2.projectPoints`` on corners built here: an oracle independent of lt3d's
    projection. Returns (boxes (N, 4) clipped to 1600 x 900, visible (N,)).
    """
    import cv2

    fwd = np.array([np.cos(cam_yaw), np.sin(cam_yaw), 0.0])
    right = np.array([np.sin(cam_yaw), -np.cos(cam_yaw), 0.0])
    cam_to_world = np.stack([right, [0.0, 0.0, -1.0], fwd], axis=1)
    world_to_cam = cam_to_world.T
    rvec, _ = cv2.Rodrigues(world_to_cam)
    tvec = -world_to_cam @ np.array([0.0, 0.0, 1.0])
    k = np.array([[500.0, 0, 800.0], [0, 500.0, 450.0], [0, 0, 1]])
    boxes, visible = [], []
    for r in rows:
        x, y, z = r[2:5]
        length, width, height = (list(r[6:9]) + [1.0, 1.0, 1.0])[:3]
        corners = np.array(
            [
                [x + sx * length / 2, y + sy * width / 2, z + sz * height / 2]
                for sx in (-1, 1)
                for sy in (-1, 1)
                for sz in (-1, 1)
            ]
        )
        depth = (corners - [0.0, 0.0, 1.0]) @ fwd
        if (depth <= 0).any():
            boxes.append([np.nan] * 4)
            visible.append(False)
            continue
        uv, _ = cv2.projectPoints(corners, rvec, tvec, k, None)
        uv = uv.reshape(-1, 2)
        x1, y1 = max(uv[:, 0].min(), 0.0), max(uv[:, 1].min(), 0.0)
        x2, y2 = min(uv[:, 0].max(), 1600.0), min(uv[:, 1].max(), 900.0)
        visible.append(bool(x2 > x1 and y2 > y1))
        boxes.append([x1, y1, x2, y2])
    return np.array(boxes), np.array(visible)


def test_rescore_branches_match_unmatched_invisible_and_two_cameras():
    cams = camera_rig([("s0", "CAM_FRONT", 0.0), ("s0", "CAM_LEFT", np.pi / 2)])
    # Box 0 ahead (10 m), box 1 ahead too, box 2 behind (invisible), box 3 at 45 deg (seen by both).
    rows = [
        ("s0", "child", 10, 0, 1, 0.8),
        ("s0", "child", 10, 3, 1, 0.6),
        ("s0", "child", -10, 0, 1, 0.4),
        ("s0", "stroller", 8, 8, 1, 0.5),
    ]
    lidar = boxes3d(rows)
    proj, vis = opencv_projection(rows, 0.0)
    assert vis.tolist() == [True, True, False, True]
    left_proj, left_vis = opencv_projection(rows, np.pi / 2)
    assert left_vis[3]
    dets = boxes2d(
        [
            ("s0", "CAM_FRONT", "child", *proj[0]),  # exact match for box 0
            ("s0", "CAM_FRONT", "adult", *proj[1]),  # right place, wrong class for box 1
            ("s0", "CAM_LEFT", "stroller", *left_proj[3]),
        ]
    )  # box 3 matched in the second camera
    result = Rescore()(lidar, Evidence(boxes2d=dets, cameras=cams))
    np.testing.assert_allclose(result.table.col("score"), [0.8 * 1.25, 0.6 * 0.75, 0.4, 0.5 * 1.25], rtol=1e-6)
    counts = result.summaries[0].totals()
    assert counts == {"up": 2, "down": 1, "unchanged": 1}
    agnostic = Rescore(class_agnostic=True)(lidar, Evidence(boxes2d=dets, cameras=cams))
    assert agnostic.table.col("score")[1] == pytest.approx(0.6 * 1.25)
    clipped = Rescore(up_factor=2.0, clip_scores=True)(lidar, Evidence(boxes2d=dets, cameras=cams))
    assert clipped.table.col("score")[0] == pytest.approx(1.0)
    assert list(result.table.col("keep_me")) == [0, 1, 2, 3]


def test_box_straddling_the_camera_plane_is_clipped_not_dropped():
    cams = camera_rig([("s0", "CAM_FRONT", 0.0)])
    # A 10 m long box centred 1 m ahead: half of it is behind the camera.
    lidar = boxes3d([("s0", "car", 1.0, 0, 1, 0.5, 10.0, 2.0, 1.5)])
    # By hand: the box's section by the near plane (0.1 m ahead) spans 2 m x 1.5 m, i.e. 10^4 pixels
    # each way at f = 500, so the clipped image box is the whole 1600 x 900 frame. Corners in front
    # only (the far half, 1-6 m ahead) would give a box narrower than the frame.
    whole_frame = boxes2d([("s0", "CAM_FRONT", "car", 0.0, 0.0, 1600.0, 900.0)])
    out = Rescore()(lidar, Evidence(boxes2d=whole_frame, cameras=cams)).table
    assert out.col("score")[0] == pytest.approx(0.625)
    # A 2D box where the front corners alone project (x = 6 m, y = +-1 m, z = +-0.75 m about the
    # camera: u = 800 +- 500/6, v = 450 +- 62.5) overlaps the clipped box by 1.4 %: no match.
    corners_only = boxes2d([("s0", "CAM_FRONT", "car", 800 - 500 / 6, 450 - 62.5, 800 + 500 / 6, 450 + 62.5)])
    narrowed = Rescore()(lidar, Evidence(boxes2d=corners_only, cameras=cams)).table
    assert narrowed.col("score")[0] == pytest.approx(0.375)


def test_rescore_with_camera_tagged_3d_evidence_and_missing_evidence():
    cams = camera_rig([("s0", "CAM_FRONT", 0.0)])
    lidar = boxes3d([("s0", "child", 10, 0, 1, 0.8), ("s0", "child", 10, 4, 1, 0.8)])
    rgb = boxes3d([("s0", "child", 10.2, 0.1, 1, 0.7)], camera="CAM_FRONT")
    out = Rescore(iou_threshold=0.5)(lidar, Evidence(rgb=rgb, cameras=cams)).table
    np.testing.assert_allclose(out.col("score"), [1.0, 0.6], rtol=1e-6)
    with pytest.raises(LT3DError, match="needs `cameras`"):
        Rescore()(lidar, Evidence(rgb=rgb))


def opencv_centre_camera(rows, cams):
    """Oracle for merged-camera evidence: the camera (of ``camera_rig`` cams) whose image the box
    centre projects into (``cv2.projectPoints``), nearest to the image centre in half-sizes; None
    if none sees it.
    """
    import cv2

    k = np.array([[500.0, 0, 800.0], [0, 500.0, 450.0], [0, 0, 1]])
    out = []
    for r in rows:
        centre = np.array([r[2:5]], dtype=np.float64)
        best, best_d = None, np.inf
        for _, name, yaw in cams:
            fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
            cam_to_world = np.stack([[np.sin(yaw), -np.cos(yaw), 0.0], [0.0, 0.0, -1.0], fwd], axis=1)
            if (centre[0] - [0.0, 0.0, 1.0]) @ fwd <= 0.1:
                continue
            rvec, _ = cv2.Rodrigues(cam_to_world.T)
            uv, _ = cv2.projectPoints(centre, rvec, -cam_to_world.T @ np.array([0.0, 0.0, 1.0]), k, None)
            u, v = uv.reshape(2)
            if 0 <= u < 1600 and 0 <= v < 900:
                d = ((u - 800) / 800) ** 2 + ((v - 450) / 450) ** 2
                if d < best_d:
                    best, best_d = name, d
        out.append(best)
    return out


def test_rescore_with_3d_evidence_merged_across_cameras():
    """FCOS3D results as a nuScenes JSON holds them have no camera column: each box is given the
    camera that sees its centre (nearest the image centre where two do), then rescoring is the same
    as with that camera named.
    """
    spec = [("s0", "CAM_FRONT", 0.0), ("s0", "CAM_FRONT_LEFT", np.deg2rad(55.0))]
    cams = camera_rig(spec)
    rgb_rows = [
        ("s0", "child", 10.2, 0.1, 1, 0.7),  # front only
        ("s0", "child", 6.0, 5.0, 1, 0.6),  # both see it; nearer the left image's centre
        ("s0", "adult", 8.0, 2.0, 1, 0.5),  # both see it; nearer the front image's centre
        ("s0", "adult", 1.0, 9.0, 1, 0.4),  # left only
        ("s0", "car", -10.0, 0.0, 1, 0.9),
    ]  # behind both: no camera
    truth = opencv_centre_camera(rgb_rows, spec)
    assert truth == ["CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_LEFT", None]
    from lt3d.cameras.rig import CameraRig, camera_boxes_to_2d

    merged = boxes3d(rgb_rows)
    projected = camera_boxes_to_2d(merged, CameraRig.from_table(cams), 0.1)
    assert projected.data.column("camera").to_pylist() == [c for c in truth if c is not None]
    tagged = boxes3d([r for r, c in zip(rgb_rows, truth) if c is not None])
    tagged = tagged.with_column("camera", np.array([c for c in truth if c is not None], dtype=object))
    lidar = boxes3d(
        [
            ("s0", "child", 10, 0, 1, 0.8),
            ("s0", "child", 6, 5.2, 1, 0.8),
            ("s0", "adult", 8, 2, 1, 0.8),
            ("s0", "adult", 1, 9, 1, 0.8),
            ("s0", "car", 30, -3, 1, 0.8),
        ]
    )
    by_merged = Rescore()(lidar, Evidence(rgb=merged, cameras=cams)).table.col("score")
    by_tagged = Rescore()(lidar, Evidence(rgb=tagged, cameras=cams)).table.col("score")
    np.testing.assert_array_equal(by_merged, by_tagged)
    assert (by_merged > 0.8).sum() >= 3  # the evidence did match


def test_pipeline_composes_and_records_provenance():
    cams = camera_rig([("s0", "CAM_FRONT", 0.0)])
    lidar = boxes3d([("s0", "child", 10, 0, 1, 0.8), ("s0", "child", 30, 0, 1, 0.8)])
    rgb = boxes3d([("s0", "child", 10.5, 0, 1, 0.7)], camera="CAM_FRONT")
    pipe = Filter(radius_m=2) | Rescore()
    assert isinstance(pipe, Pipeline) and len((pipe | Rescore()).stages) == 3
    result = pipe(lidar, Evidence(rgb=rgb, cameras=cams))
    assert len(result.table) == 1
    assert [p["stage"] for p in result.table.provenance] == ["filter", "rescore"]
    assert result.table.provenance[0]["parameters"]["radius_m"] == 2
    with pytest.raises(LT3DError, match="needs `cameras`"):  # checked before the filter runs
        Pipeline([Filter(), Rescore()])(lidar, Evidence(rgb=rgb))


def test_projection_matches_real_nuscenes_2d_boxes(nusc_infos):
    """Our projection of the 69-box keyframe against the stored per-camera 2D boxes (mmdet3d)."""
    from lt3d.cameras.projection import BOX_EDGES, project_in_cameras_kernel
    from lt3d.cameras.rig import CameraRig, box_arrays
    from lt3d.data.mmdet3d_infos import read_infos

    tables = read_infos(nusc_infos)
    info = json.loads(nusc_infos.read_text())["data_list"][0]
    rig = CameraRig.from_table(tables.cameras)
    center, lwh, quat = box_arrays(tables.gt)
    errors = []
    for cam, instances in info["cam_instances"].items():
        k = rig.keys.index(f"{info['token']}|{cam}")
        boxes, _ = project_in_cameras_kernel(
            center, lwh, quat, np.full(len(center), k), rig.rot, rig.trans, rig.intr, rig.wh, 0.1, BOX_EDGES
        )
        cam_xyz = (center - rig.trans[k]) @ rig.rot[k]
        uv = rig.intr[k, :2] * cam_xyz[:, :2] / cam_xyz[:, 2:] + rig.intr[k, 2:]
        for inst in instances:
            if inst["bbox_label_3d"] < 0:
                continue
            offset = np.linalg.norm(uv - inst["center_2d"], axis=1)
            offset[cam_xyz[:, 2] <= 0] = np.inf
            j = int(np.argmin(offset))
            assert offset[j] < 0.01  # the box centre lands on the stored centre
            x1, y1, x2, y2 = inst["bbox"]
            if x1 > 0.5 and y1 > 0.5 and x2 < 1599.5 and y2 < 899.5:  # not truncated by the image border
                errors.append(np.abs(boxes[j] - inst["bbox"]).max())
    assert len(errors) >= 60
    assert np.median(errors) < 0.05 and max(errors) < 1.0


def test_rescore_and_late_fusion_refuse_a_frame_mismatch():
    from dataclasses import replace

    from lt3d.fusion import LateFusion

    cams = replace(camera_rig([("s0", "CAM_FRONT", 0.0)]), frame=Frame.GLOBAL)
    lidar = boxes3d([("s0", "child", 10, 0, 1, 0.8)], frame=Frame.EGO)
    dets = boxes2d([("s0", "CAM_FRONT", "child", 700, 400, 900, 500)])
    with pytest.raises(LT3DError, match="LiDAR table is in the ego frame but the cameras table in the global frame"):
        Rescore()(lidar, Evidence(boxes2d=dets, cameras=cams))
    with pytest.raises(LT3DError, match="ego frame but the cameras table in the global frame"):
        LateFusion()(lidar, Evidence(boxes2d=dets, cameras=cams))


def _visible_by_clipped_projection(corners_cam, fx, fy, cx, cy, width, height, near_m):
    """Oracle written here: a box's camera-frame corners (8, 3) -> whether any of it shows in the
    image, clipping its 12 edges (pairs of corners that differ in one coordinate sign) against the
    near plane and projecting what is in front.
    """
    points = [c for c in corners_cam if c[2] >= near_m]
    for a in range(8):
        for b in range(a + 1, 8):
            if bin(a ^ b).count("1") != 1:
                continue
            za, zb = corners_cam[a, 2], corners_cam[b, 2]
            if (za < near_m) != (zb < near_m):
                t = (near_m - za) / (zb - za)
                points.append(corners_cam[a] + t * (corners_cam[b] - corners_cam[a]))
    if not points:
        return False
    p = np.array(points)
    u, v = fx * p[:, 0] / p[:, 2] + cx, fy * p[:, 1] / p[:, 2] + cy
    x1, x2 = np.clip(u.min(), 0, width), np.clip(u.max(), 0, width)
    y1, y2 = np.clip(v.min(), 0, height), np.clip(v.max(), 0, height)
    return bool(x2 > x1 and y2 > y1)


def test_the_bounding_sphere_cull_only_drops_boxes_that_show_nowhere():
    """Rescore and late fusion skip a (box, camera) pair when the box's bounding sphere is wholly
    behind the near plane or beyond an image side; every pair skipped must be invisible by a full
    clipped projection, and the random pairs must exercise both outcomes.
    """
    from scipy.spatial.transform import Rotation

    from lt3d.cameras.projection import _outside_view

    rng = np.random.default_rng(7)
    signs = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])
    culled = visible = 0
    for _ in range(4000):
        cam_rot = Rotation.random(random_state=rng).as_matrix()
        cam_trans = rng.uniform(-5, 5, 3)
        width, height = 1600.0, 900.0
        intr = np.array([rng.uniform(300, 1500), rng.uniform(300, 1500), rng.uniform(0, width), rng.uniform(0, height)])
        lwh = rng.uniform(0.2, 12.0, 3)
        box_rot = Rotation.random(random_state=rng).as_matrix()
        center = cam_trans + rng.normal(0, 15, 3)
        corners = center + (signs * lwh) @ box_rot.T
        corners_cam = (corners - cam_trans) @ cam_rot
        shows = _visible_by_clipped_projection(corners_cam, *intr, width, height, 0.1)
        radius = 0.5 * float(np.linalg.norm(lwh))
        skipped = _outside_view(center, radius, cam_rot, cam_trans, intr, width, height, 0.1)
        assert not (skipped and shows), (center, lwh, intr)
        culled += skipped
        visible += shows
    assert culled > 1000 and visible > 500, (culled, visible)


def test_threaded_row_ranges_equal_one_call(monkeypatch):
    """Rescore, late fusion's projection, the 2D GT and the evaluator's nearest-other-class search
    split their rows into ranges run in threads on large tables; forced onto a small case (ranges
    of a few rows, 3 threads), each must give exactly what one call gives.
    """
    import dataclasses

    import lt3d.parallel
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.eval import load_config
    from lt3d.eval.inputs import prepare_inputs
    from lt3d.eval.matching import nearest_other_class
    from lt3d.fusion import LateFusion
    from lt3d.sim.detectors import simulate_2d, simulate_lidar, simulate_world

    world = simulate_world(n_samples=12, gt_per_sample=30, seed=4)
    lidar, boxes2d = simulate_lidar(world, max_per_sample=80), simulate_2d(world, max_per_camera=20)
    evidence = Evidence(boxes2d=boxes2d, cameras=world.cameras)
    cfg = load_config("nuscenes-lt3d")
    inputs = prepare_inputs(world.gt, lidar, cfg, world.frames, world.bike_racks)

    def outputs():
        matches = LateFusion.from_preset("lt3d-lf").match(lidar, evidence)
        return (
            Rescore().match_status(lidar, evidence),
            *dataclasses.astuple(matches),
            project_gt_2d(world.gt, world.cameras).data,
            nearest_other_class(inputs.pred, inputs.gt, len(inputs.sample_tokens), cfg.taxonomy.lca_matrix, False),
        )

    one_call = outputs()
    calls = []
    real = lt3d.parallel.map_row_chunks

    def counted(fn, n_rows):
        parts = real(fn, n_rows)
        calls.append(len(parts))
        return parts

    monkeypatch.setattr(lt3d.parallel, "MIN_ROWS_PER_THREAD", 7)
    monkeypatch.setattr(lt3d.parallel, "usable_cpus", lambda: 3)
    for module in ("lt3d.fusion.rescore", "lt3d.eval.matching"):
        monkeypatch.setattr(f"{module}.map_row_chunks", counted)
    monkeypatch.setattr(lt3d.parallel, "map_row_chunks", counted)
    threaded = outputs()
    assert calls and min(calls) == 3, calls
    assert len(threaded) == len(one_call)
    for a, b in zip(one_call, threaded):
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        elif hasattr(a, "equals"):
            assert a.equals(b)
        else:
            assert a == b


def test_each_stage_names_the_evidence_it_needs_and_its_output_slug():
    """needs() per stage, checked by check_needs from the names alone (what the CLI has before it
    reads a file), inner stages of a pipeline by their own name; output_slug() by hand.
    """
    from lt3d.fusion import Ensemble, Filter, LateFusion, Rescore
    from lt3d.fusion.stage import check_needs

    assert Filter().needs() == (("rgb",),)
    assert Rescore().needs() == (("cameras",), ("boxes2d", "rgb"))
    assert LateFusion().needs() == (("boxes2d",), ("cameras",))
    assert Ensemble().needs() == (("others",),)
    check_needs(Filter() | Rescore(), {"rgb", "cameras"})  # rescore projects the RGB 3D boxes
    with pytest.raises(LT3DError, match=r"^stage 'rescore' needs `boxes2d` or `rgb` evidence, which was not given$"):
        check_needs(Rescore(), {"cameras"})
    with pytest.raises(LT3DError, match=r"^stage 'latefusion' needs `cameras` evidence"):
        check_needs(Filter() | LateFusion(), {"rgb", "boxes2d"})

    class Plain:  # a stage of one's own, without needs(): nothing is required of it
        name = "mine"

    check_needs(Plain(), set())

    assert Filter(radius_m=2.0).output_slug() == "filter-r2"
    assert Rescore().output_slug() == "rescore-iou0.5"
    assert (Filter(radius_m=2.0) | Rescore()).output_slug() == "filter-r2+rescore-iou0.5"
    assert LateFusion.from_preset("lt3d-lf").output_slug() == "latefusion-lt3d-lf"
    other = Filter(radius_m=2.0, min_rgb_score=0.3).output_slug()
    assert (
        re.fullmatch(r"filter-r2-[0-9a-f]{6}", other) and other != Filter(radius_m=2.0, min_rgb_score=0.4).output_slug()
    )

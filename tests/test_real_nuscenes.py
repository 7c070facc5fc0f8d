"""The real nuScenes keyframe (../shared) converts to a global-frame Boxes3D table."""

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import require_shared

from lt3d.data.mmdet3d_infos import read_infos


def test_real_keyframe_gt_in_global_frame(nusc_infos):
    tables = read_infos(nusc_infos)
    # 69 annotated boxes; one (label -1) is outside the 10 detection classes and is dropped.
    assert len(tables.gt) + tables.dropped_unlabelled == 69 and tables.dropped_unlabelled == 1
    assert tables.gt.frame.value == "global"
    counts = dict(zip(*np.unique(tables.gt.col("label").astype(str), return_counts=True)))
    assert counts == {
        "pedestrian": 30,
        "barrier": 22,
        "car": 8,
        "traffic_cone": 3,
        "truck": 2,
        "bicycle": 1,
        "bus": 1,
        "construction_vehicle": 1,
    }
    info = json.loads(nusc_infos.read_text())["data_list"][0]
    # Box 0 by hand: lidar (18.414, 59.516, 0.770) -> ego: lidar2ego = [R|t]; ego -> global.
    lidar2ego = np.array(info["lidar_points"]["lidar2ego"])
    ego2global = np.array(info["ego2global"])
    x, y, z = info["instances"][0]["bbox_3d"][:3]
    ego = lidar2ego[:3, :3] @ [x, y, z] + lidar2ego[:3, 3]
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
    # The infos carry their own 10-class labels: a --taxonomy would be silently ignored, so it is refused.
    code, _, err = run_cli("gt", "--infos", nusc_infos, "--taxonomy", "av2", "-o", tmp_path / "gt2")
    assert code == 1 and "--taxonomy applies to --dataroot only" in err and not (tmp_path / "gt2").exists()


def test_gt2d_matches_the_infos_2d_boxes(nusc_infos):
    """Our projected 2D GT against mmdet3d's stored per-camera boxes (made by its own projection
    code): each of our boxes has its counterpart within a few pixels (truncated boxes differ most),
    and the only boxes of theirs we lack are the 3 pedestrians no sensor saw (gt2d drops them).
    """
    from lt3d.data.gt2d import project_gt_2d

    tables = read_infos(nusc_infos)
    gt2d = project_gt_2d(tables.gt, tables.cameras)
    info = json.loads(nusc_infos.read_text())["data_list"][0]
    unseen = sum((inst["num_lidar_pts"] + inst["num_radar_pts"]) == 0 for inst in info["instances"])
    assert unseen == 3
    diffs, missing = [], 0
    for cam, instances in info["cam_instances"].items():
        ours = gt2d.filter(np.asarray(gt2d.data.column("camera").to_pylist()) == cam)
        theirs = np.array([inst["bbox"] for inst in instances if inst["bbox_label_3d"] >= 0]).reshape(-1, 4)
        missing += len(theirs) - len(ours)
        mine = np.stack([ours.col(c).astype(np.float64) for c in ("x1", "y1", "x2", "y2")], axis=1)
        for box in mine:  # nearest of theirs by the sum of corner offsets
            err = np.abs(theirs - box).sum(axis=1)
            diffs.append(np.abs(theirs[np.argmin(err)] - box).max())
    diffs = np.array(diffs)
    assert missing == unseen
    assert np.median(diffs) < 2.0 and (diffs < 10.0).mean() > 0.9, np.sort(diffs)[-10:]


def test_lt3d_to_nuscenes_class_mapping_by_hand():
    from lt3d.taxonomy import class_mapping, load_taxonomy

    m = class_mapping(load_taxonomy("nuscenes-lt3d"), load_taxonomy("nuscenes"))
    assert {c for c, t in m.items() if t == "pedestrian"} == {"adult", "child", "police_officer", "construction_worker"}
    assert m["car"] == "car" and m["bus"] == "bus" and m["traffic_cone"] == "traffic_cone"
    assert not {"stroller", "personal_mobility", "emergency_vehicle", "debris", "pushable_pullable"} & set(m)


def test_bundled_pipeline_on_the_real_keyframe(nusc_infos, run_cli, tmp_path):
    """Detect (bundled synth-tiny CenterPoint, FCOS3D, CenterNet2-lite) -> filter -> rescore ->
    relabel to the 10 nuScenes classes -> eval against the keyframe's GT: every step exits 0 and
    writes a valid table. The scores mean little: the weights never saw real data.
    """
    from lt3d.tables.io import read_parquet
    from lt3d.tables.schema import TableKind

    def ok(*args):
        code, out, err = run_cli(*args)
        assert code == 0, err
        return out

    ok("gt", "--infos", nusc_infos, "-o", tmp_path / "gt")
    for name in ("centerpoint", "fcos3d", "centernet2"):
        ok("detect", name, "--checkpoint", "synth-tiny", "--infos", nusc_infos, "-o", tmp_path / f"{name}.parquet")
    ok(
        "filter",
        "--lidar",
        tmp_path / "centerpoint.parquet",
        "--rgb",
        tmp_path / "fcos3d.parquet",
        "--radius",
        "4",
        "-o",
        tmp_path / "filtered.parquet",
    )
    ok(
        "rescore",
        "--lidar",
        tmp_path / "filtered.parquet",
        "--cameras",
        tmp_path / "gt" / "cameras.parquet",
        "--boxes2d",
        tmp_path / "centernet2.parquet",
        "-o",
        tmp_path / "fused.parquet",
    )
    out = ok("convert", tmp_path / "fused.parquet", "-o", tmp_path / "fused10.parquet", "--to-taxonomy", "nuscenes")
    assert "relabelled into nuscenes" in out
    ok(
        "eval",
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "fused10.parquet",
        "--protocol",
        "nuscenes",
        "-o",
        tmp_path / "eval",
        "--no-plots",
        "-q",
    )
    fused = read_parquet(tmp_path / "fused.parquet", TableKind.BOXES3D)
    fused10 = read_parquet(tmp_path / "fused10.parquet", TableKind.BOXES3D)
    assert fused.frame.value == "global" and fused.samples == ("ca9a282c9e77460f8360f564131a8af5",)
    assert fused10.taxonomy == "nuscenes" and 0 < len(fused10) <= len(fused)
    assert set(fused10.col("label")) <= {
        "car",
        "truck",
        "bus",
        "trailer",
        "construction_vehicle",
        "pedestrian",
        "motorcycle",
        "bicycle",
        "traffic_cone",
        "barrier",
    }
    summary = json.loads((tmp_path / "eval" / "metrics_summary.json").read_text())
    assert 0.0 <= summary["mean_ap"] <= 1.0


@pytest.fixture
def nusc_pkl(nusc_infos):
    return require_shared(nusc_infos.parent / "n015-2018-07-24-11-22-45+0800.pkl")


def test_the_original_pkl_reads_as_its_json_conversion(nusc_pkl, nusc_infos, run_cli, tmp_path):
    """mmdetection3d's own .pkl (restricted unpickler) gives the same tables as the JSON made from
    it; the images are found where mmdet3d's data prefixes put them (the .pkl names bare files).
    """
    from_pkl, from_json = read_infos(nusc_pkl), read_infos(nusc_infos)
    for name in ("gt", "frames", "cameras"):
        a, b = getattr(from_pkl, name).data, getattr(from_json, name).data
        assert a.column_names == b.column_names
        for col in a.column_names:
            x, y = a.column(col).to_pylist(), b.column(col).to_pylist()
            if isinstance(next((v for v in x if v is not None), None), float):
                np.testing.assert_array_equal(np.array(x, float), np.array(y, float), err_msg=f"{name}.{col}")
            else:
                assert x == y, (name, col)
    assert all(Path(p).is_file() for p in from_pkl.cameras.data.column("image_path").to_pylist())
    code, out, err = run_cli("gt", "--infos", nusc_pkl, "-o", tmp_path / "gt")
    assert code == 0 and "68 GT boxes" in out, err
    # The scene is the log here (these infos hold no scene token), not the dataset version.
    assert set(from_pkl.frames.data.column("scene").to_pylist()) == {"n015-2018-07-24-11-22-45+0800"}
    code, _, err = run_cli("gt", "--infos", nusc_pkl, "--split", "val", "-o", tmp_path / "gt2")
    assert code == 1 and "an infos file is one split already" in err and not (tmp_path / "gt2").exists()


def test_attributes_come_from_the_camera_instances(nusc_infos):
    """Each camera instance's attr_label lands on its 3D instance. Oracle: the 3D instance whose
    centre, projected with the infos' own cam2img @ lidar2cam, falls on the camera instance's stored
    center_2d (the other route between the two lists).
    """
    info = json.loads(nusc_infos.read_text())["data_list"][0]
    names = [
        "cycle.with_rider",
        "cycle.without_rider",
        "pedestrian.moving",
        "pedestrian.standing",
        "pedestrian.sitting_lying_down",
        "vehicle.moving",
        "vehicle.parked",
        "vehicle.stopped",
        None,
    ]
    kept = [inst for inst in info["instances"] if inst["bbox_label_3d"] >= 0]
    centres = np.array([inst["bbox_3d"][:3] for inst in kept])
    expected = [None] * len(kept)
    for cam, instances in info["cam_instances"].items():
        image = info["images"][cam]
        proj = (
            np.asarray(image["cam2img"])[:3, :3]
            @ (np.asarray(image["lidar2cam"]) @ np.c_[centres, np.ones(len(kept))].T)[:3]
        )
        uv = (proj[:2] / proj[2]).T
        for inst in instances:
            d = np.linalg.norm(uv - inst["center_2d"], axis=1) + 1e6 * (proj[2] <= 0)
            j = int(np.argmin(d))
            if d[j] < 2.0 and expected[j] is None:
                expected[j] = names[inst["attr_label"]]
    got = read_infos(nusc_infos).gt.data.column("attribute").to_pylist()
    assert sum(a is not None for a in expected) == 43  # the boxes some camera sees
    assert got == expected


def test_a_pickle_that_holds_more_than_data_is_refused(tmp_path, run_cli):
    import pickle

    # What a malicious or foreign pickle does: reference a callable (here a harmless one).
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"data_list": [print]}))
    code, _, err = run_cli("gt", "--infos", tmp_path / "evil.pkl", "-o", tmp_path / "g")
    assert code == 1 and "refusing to load builtins.print" in err, err
    (tmp_path / "old.pkl").write_bytes(pickle.dumps({"infos": [{"token": "t"}], "metadata": {"version": "v1.0-mini"}}))
    code, _, err = run_cli("gt", "--infos", tmp_path / "old.pkl", "-o", tmp_path / "g")
    assert code == 1 and "older layout lacks or mistypes a field" in err
    assert not (tmp_path / "g").exists()


def test_the_older_infos_layout_reads_as_the_v1_layout(nusc_infos, tmp_path):
    """The keyframe rewritten by hand in the older layout (gt_boxes/gt_names, cams with
    sensor2lidar, translation + quaternion poses; quaternions by scipy) reads into the same GT,
    frames and cameras as the v1.x file (attributes aside: the older layout has no cam_instances).
    """
    import pickle

    from scipy.spatial.transform import Rotation

    def quat_wxyz(matrix):
        x, y, z, w = Rotation.from_matrix(np.asarray(matrix)[:3, :3]).as_quat()
        return [w, x, y, z]

    doc = json.loads(nusc_infos.read_text())
    classes = [
        "car",
        "truck",
        "trailer",
        "bus",
        "construction_vehicle",
        "bicycle",
        "motorcycle",
        "pedestrian",
        "traffic_cone",
        "barrier",
    ]
    old = []
    for info in doc["data_list"]:
        inst = info["instances"]
        lidar2ego, ego2global = np.asarray(info["lidar_points"]["lidar2ego"]), np.asarray(info["ego2global"])
        cams = {}
        for cam, image in info["images"].items():
            sensor2lidar = np.linalg.inv(np.asarray(image["lidar2cam"]))
            cams[cam] = {
                "data_path": f"./data/nuscenes/samples/{cam}/{image['img_path']}",
                "sensor2lidar_rotation": sensor2lidar[:3, :3].tolist(),
                "sensor2lidar_translation": sensor2lidar[:3, 3].tolist(),
                "cam_intrinsic": np.asarray(image["cam2img"])[:3, :3].tolist(),
            }
        old.append(
            {
                "token": info["token"],
                "timestamp": int(round(info["timestamp"] * 1e6)),
                "lidar_path": f"./data/nuscenes/samples/LIDAR_TOP/{info['lidar_points']['lidar_path']}",
                "lidar2ego_translation": lidar2ego[:3, 3].tolist(),
                "lidar2ego_rotation": quat_wxyz(lidar2ego),
                "ego2global_translation": ego2global[:3, 3].tolist(),
                "ego2global_rotation": quat_wxyz(ego2global),
                "gt_boxes": np.array([i["bbox_3d"] for i in inst]),
                "gt_velocity": np.array([i["velocity"] for i in inst]),
                "gt_names": np.array(
                    [classes[i["bbox_label_3d"]] if i["bbox_label_3d"] >= 0 else "ignore" for i in inst]
                ),
                "num_lidar_pts": np.array([i["num_lidar_pts"] for i in inst]),
                "num_radar_pts": np.array([i["num_radar_pts"] for i in inst]),
                "cams": cams,
            }
        )
    path = tmp_path / "old.pkl"
    path.write_bytes(pickle.dumps({"infos": old, "metadata": {"version": "v1.0-mini"}}))
    # The sensor files sit beside the v1.x infos: point the older file's folder there.
    (tmp_path / "samples").symlink_to(nusc_infos.parent / "samples")
    from_old, from_new = read_infos(path), read_infos(nusc_infos)
    for name in ("gt", "frames", "cameras"):
        a, b = getattr(from_old, name).data, getattr(from_new, name).data
        for col in b.column_names:
            if col in ("attribute", "image_path"):
                continue
            x, y = a.column(col).to_pylist(), b.column(col).to_pylist()
            if isinstance(next((v for v in y if v is not None), None), float):
                np.testing.assert_allclose(np.array(x, float), np.array(y, float), atol=1e-6, err_msg=f"{name}.{col}")
            else:
                assert x == y, (name, col)
    assert [Path(p).name for p in from_old.cameras.data.column("image_path").to_pylist()] == [
        Path(p).name for p in from_new.cameras.data.column("image_path").to_pylist()
    ]


@pytest.mark.slow
def test_render_draws_the_real_keyframe_from_its_infos(nusc_pkl, run_cli, tmp_path, monkeypatch):
    """Render reads what mmdet3d users have (the .pkl and its files), gives each prediction table
    its own line style and legend entry, and keeps score labels inside the axes.
    """
    code, _, err = run_cli("gt", "--infos", nusc_pkl, "-o", tmp_path / "gt")
    assert code == 0, err
    from lt3d.tables import read_parquet, write_parquet

    gt = read_parquet(tmp_path / "gt" / "gt.parquet")
    write_parquet(gt.with_column("score", np.full(len(gt), 0.9)), tmp_path / "a.parquet")
    shifted = gt.with_column("x", gt.col("x") + 1.0).with_column("score", np.full(len(gt), 0.8))
    write_parquet(shifted, tmp_path / "b.parquet")
    token = gt.data.column("sample_token")[0].as_py()
    import lt3d.plotting as plotting

    figures = []
    real_save = plotting.save_figure

    def keep_figure(fig, path, *args, **kw):
        figures.append(fig)
        return real_save(fig, path, *args, **kw)

    monkeypatch.setattr(plotting, "save_figure", keep_figure)
    code, out, err = run_cli(
        "render",
        "--infos",
        nusc_pkl,
        "--sample",
        token,
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "a.parquet",
        "--pred",
        tmp_path / "b.parquet",
        "-o",
        tmp_path / "r.png",
    )
    assert code == 0, err
    import cv2

    assert cv2.imread(str(tmp_path / "r.png")).shape[1] > 1000
    bev = figures[0].axes[0]
    legends = [c for c in bev.get_children() if type(c).__name__ == "Legend"]
    tables = next(lg for lg in legends if lg.get_title().get_text() == "tables")
    assert [t.get_text() for t in tables.get_texts()] == [f"GT ({len(gt)})", f"a ({len(gt)})", f"b ({len(gt)})"]
    styles = [h.get_linestyle() for h in tables.legend_handles]
    assert len(set(styles)) == 3  # solid, and one style per prediction table
    assert all(t.get_clip_on() for t in bev.texts)
    assert "(m" in bev.get_xlabel() and "(m" in bev.get_ylabel()
    titles = [a.get_title() for a in figures[0].axes[1:]]
    assert sorted(titles) == sorted(
        ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]
    )  # every image found and drawn


@pytest.mark.slow
def test_render_draws_an_av2_sweep(av2_root, run_cli, tmp_path):
    from lt3d.data.av2 import AV2Dataset

    ds = AV2Dataset(av2_root / "sensor", "val")
    log = next(lg for lg in ds.logs if ds.lidar_timestamps(lg))
    token = f"{log}:{ds.lidar_timestamps(log)[0]}"
    code, _, err = run_cli("gt", "--av2-root", av2_root / "sensor", "--split", "val", "-o", tmp_path / "gt")
    assert code == 0, err
    code, _, err = run_cli(
        "render",
        "--av2-root",
        av2_root / "sensor",
        "--sample",
        token,
        "--gt",
        tmp_path / "gt",
        "-o",
        tmp_path / "av2.png",
    )
    assert code == 0 and (tmp_path / "av2.png").stat().st_size > 10000, err
    # A global-frame table on an ego-frame dataset is refused.
    from dataclasses import replace

    from lt3d.tables import Frame, read_parquet, write_parquet

    gt = read_parquet(tmp_path / "gt" / "gt.parquet")
    write_parquet(replace(gt.with_column("score", np.full(len(gt), 0.5)), frame=Frame.GLOBAL), tmp_path / "g.parquet")
    code, _, err = run_cli(
        "render",
        "--av2-root",
        av2_root / "sensor",
        "--sample",
        token,
        "--pred",
        tmp_path / "g.parquet",
        "-o",
        tmp_path / "x.png",
    )
    assert code == 1 and "the g table is in the global frame, but this dataset's sensors are in the ego frame" in err
    assert not (tmp_path / "x.png").exists()


def _fake_mmdet3d_boxes_class(monkeypatch, name: str):
    """A class that pickles as mmdet3d's box class would (module path and attributes), without mmdet3d."""
    import sys
    import types

    module = "mmdet3d.structures.bbox_3d.lidar_box3d"
    parts = module.split(".")
    for i in range(1, len(parts) + 1):
        monkeypatch.setitem(sys.modules, ".".join(parts[:i]), types.ModuleType(".".join(parts[:i])))
    cls = type(name, (), {"__module__": module})
    setattr(sys.modules[module], name, cls)
    return cls


def test_mmdet3d_results_pkl_converts_with_its_infos(nusc_pkl, run_cli, tmp_path, monkeypatch):
    """A results.pkl as mmdet3d dumps it (LiDARInstance3DBoxes of bottom-centred LiDAR-frame boxes,
    torch tensors), holding the keyframe's own GT: converted with the infos it must give back the
    GT table that read_infos builds (itself checked against a hand computation above).
    """
    import pickle

    import torch

    boxes_cls = _fake_mmdet3d_boxes_class(monkeypatch, "LiDARInstance3DBoxes")
    from lt3d.data.mmdet3d_infos import load_infos_document

    info = load_infos_document(nusc_pkl)["data_list"][0]
    kept = [inst for inst in info["instances"] if inst["bbox_label_3d"] >= 0]
    rows = np.array([[*inst["bbox_3d"], *inst["velocity"]] for inst in kept], dtype=np.float64)
    rows[:, 2] -= rows[:, 5] / 2  # mmdet3d's boxes stand on their bottom centre
    boxes = boxes_cls()
    boxes.tensor, boxes.box_dim, boxes.with_yaw = torch.tensor(rows, dtype=torch.float32), 9, True
    scores = torch.linspace(0.9, 0.2, len(kept))
    labels = torch.tensor([inst["bbox_label_3d"] for inst in kept])
    (tmp_path / "results.pkl").write_bytes(
        pickle.dumps([{"pts_bbox": {"boxes_3d": boxes, "scores_3d": scores, "labels_3d": labels}}])
    )
    code, out, err = run_cli("convert", tmp_path / "results.pkl", "--infos", nusc_pkl, "-o", tmp_path / "r.parquet")
    assert code == 0, err
    from lt3d.tables import read_parquet

    got, gt = read_parquet(tmp_path / "r.parquet"), read_infos(nusc_pkl).gt
    assert got.frame.value == "global" and got.data.column("label").to_pylist() == gt.data.column("label").to_pylist()
    for col in ("x", "y", "z", "length", "width", "height", "yaw", "vx", "vy"):
        np.testing.assert_allclose(got.col(col), gt.col(col), atol=2e-4, err_msg=col)  # float32 tensors
    np.testing.assert_allclose(got.col("score"), scores.numpy(), rtol=1e-6)
    # Evaluated without --protocol, the converted 10-class results are scored by the nuscenes
    # protocol (#28: this used to fail with "not 'nuscenes-lt3d' as --taxonomy says").
    code, _, err = run_cli("gt", "--infos", nusc_pkl, "-o", tmp_path / "gt")
    assert code == 0, err
    code, out, err = run_cli(
        "eval",
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "r.parquet",
        "-o",
        tmp_path / "ev",
        "--plots",
        "none",
        "-q",
    )
    assert code == 0, err
    assert "eval: protocol nuscenes (" in out
    summary = json.loads((tmp_path / "ev" / "metrics_summary.json").read_text())
    assert summary["cfg"]["name"] == "nuscenes"
    # The boxes are the GT itself, so every class with GT scores high (not all exactly 1: the
    # evaluator's GT filters keep fewer pedestrians than the predictions hold; AP 0.90 here).
    assert all(summary["label_aps"][c]["0.5"] >= 0.9 for c, n in summary["lt3d"]["num_gt"].items() if n > 0)
    # Without the infos there are no tokens or poses; a pickle with anything but data is refused.
    code, _, err = run_cli("convert", tmp_path / "results.pkl", "-o", tmp_path / "x.parquet")
    assert code == 1 and "needs --infos" in err
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps([{"pts_bbox": {"boxes_3d": print}}]))
    code, _, err = run_cli("convert", tmp_path / "evil.pkl", "--infos", nusc_pkl, "-o", tmp_path / "x.parquet")
    assert code == 1 and "refusing to load builtins.print" in err
    cam_cls = _fake_mmdet3d_boxes_class(monkeypatch, "CameraInstance3DBoxes")
    cam = cam_cls()
    cam.tensor = torch.zeros(0, 9)
    (tmp_path / "cam.pkl").write_bytes(pickle.dumps([{"img_bbox": {"boxes_3d": cam}}]))
    code, _, err = run_cli("convert", tmp_path / "cam.pkl", "--infos", nusc_pkl, "-o", tmp_path / "x.parquet")
    assert code == 1 and "camera boxes" in err
    assert not (tmp_path / "x.parquet").exists()

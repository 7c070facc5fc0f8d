"""Dataset readers and the synthetic world: devkit loading and GT parity, determinism, sweeps,
the real nuScenes keyframe's LiDAR and the real AV2 logs.
"""

import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import error_lines

from lt3d.data.nuscenes import NuScenesDataset
from lt3d.data.synth import SynthConfig, generate
from lt3d.geometry import points_in_boxes
from lt3d.taxonomy import load_taxonomy

SMALL = SynthConfig(
    scenes=4, splits=(2, 1, 1), samples_per_scene=4, sweeps=3, image_scale=0.25, objects_per_scene=60, seed=5
)


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    generate(root, SMALL)
    return root


def import_devkit_nuscenes():
    from helpers import require_reference

    return require_reference("nuscenes.nuscenes", "nuscenes-devkit")


def test_synthetic_world_layout_and_reader(synth_root):
    assert (synth_root / "v1.0-mini" / "sample.json").is_file()
    splits = json.loads((synth_root / "splits.json").read_text())
    assert len(splits["train"]) == 2 and splits["val"] == ["scene-0103"] and len(splits["test"]) == 1
    official = json.loads((Path(__file__).parents[1] / "lt3d" / "data" / "nuscenes_splits.json").read_text())
    for split in ("train", "val", "test"):  # every name's split is its official one
        assert set(splits[split]) <= set(official[split]), split
    ds = NuScenesDataset(synth_root, "v1.0-mini")
    assert ds.num_samples == 16
    assert len(ds.split_samples("test")) == 4 and not set(ds.split_samples("test")) & set(ds.split_samples("train"))
    val = ds.split_samples("val")
    assert val == ds.split_samples("mini_val") and len(val) == 4
    tables = ds.gt_tables(val)
    gt = tables.gt
    assert gt.frame.value == "global" and len(gt) > 50
    from lt3d.taxonomy import load_taxonomy

    assert set(gt.col("label")) <= set(load_taxonomy("nuscenes-lt3d").classes)
    assert set(gt.col("category")) >= {"vehicle.car", "human.pedestrian.adult"}
    assert len(tables.frames) == 4 and len(tables.cameras) == 24
    image = cv2.imread(str(tables.cameras.col("image_path")[0]))
    assert image.shape == (225, 400, 3)


def test_lidar_counts_and_sweep_aggregation(synth_root):
    ds = NuScenesDataset(synth_root, "v1.0-mini")
    token = ds.split_samples("all")[5]
    gt = ds.gt_tables([token]).gt
    single = ds.lidar_points(token, 1)
    assert single.shape[1] == 5 and (single[:, 4] == 0).all()
    key = int(ds.keyframe["LIDAR_TOP"][ds.sample(token)])
    lidar2global = ds.sd_pose_global(key)
    xyz = single[:, :3].astype(np.float64) @ lidar2global[:3, :3].T + lidar2global[:3, 3]
    centre = np.stack([gt.col(c) for c in "xyz"], 1)
    lwh = np.stack([gt.col(c) for c in ("length", "width", "height")], 1)
    counted = points_in_boxes(xyz, centre, lwh, gt.col("yaw").astype(np.float64)).sum(axis=0)
    # num_lidar_pts comes from the ray cast; points inside the (possibly overlapping) boxes agree.
    assert np.mean(counted == gt.col("num_lidar_pts")) > 0.8
    assert np.corrcoef(counted, gt.col("num_lidar_pts"))[0, 1] > 0.99
    multi = ds.lidar_points(token, 3)
    assert len(multi) > 2 * len(single)
    np.testing.assert_allclose(np.unique(multi[:, 4]), [0.0, 0.05, 0.1], atol=1e-6)
    # Ground returns of the previous sweeps, moved into the keyframe frame, lie on the ground plane.
    lagged = multi[multi[:, 4] > 0]
    global_z = lagged[:, :3].astype(np.float64) @ lidar2global[2, :3] + lidar2global[2, 3]
    assert np.median(np.abs(global_z[global_z < 0.2])) < 0.05


@pytest.mark.slow  # generates a second world: CI's long tier; the default tier stays under 3 minutes
def test_generation_is_deterministic(synth_root, tmp_path):
    generate(tmp_path, SynthConfig(**{**SMALL.__dict__, "scenes": 1, "splits": None}))
    a = json.loads((synth_root / "v1.0-mini" / "sample_annotation.json").read_text())
    b = json.loads((tmp_path / "v1.0-mini" / "sample_annotation.json").read_text())
    first_scene = [x for x in a if x["token"] in {y["token"] for y in b}]
    assert first_scene == b
    name = sorted((tmp_path / "samples" / "LIDAR_TOP").iterdir())[0].name
    assert (tmp_path / "samples" / "LIDAR_TOP" / name).read_bytes() == (
        synth_root / "samples" / "LIDAR_TOP" / name
    ).read_bytes()


def _scene_content(root: Path) -> dict[str, list]:
    """{scene name: its annotations and sample tokens}, read from the JSON tables directly."""
    tables = {
        name: json.loads((root / "v1.0-mini" / f"{name}.json").read_text())
        for name in ("scene", "sample", "sample_annotation")
    }
    scene_of = {s["token"]: s["name"] for s in tables["scene"]}
    sample_scene = {s["token"]: scene_of[s["scene_token"]] for s in tables["sample"]}
    out: dict[str, list] = {}
    for s in tables["sample"]:
        out.setdefault(sample_scene[s["token"]], []).append(("sample", s["token"], s["timestamp"]))
    for a in tables["sample_annotation"]:
        out[sample_scene[a["sample_token"]]].append(("ann", a["token"], a["translation"], a["size"], a["rotation"]))
    return {k: sorted(v, key=repr) for k, v in out.items()}


def test_worlds_of_one_seed_agree_on_every_scene_they_share(tmp_path):
    """The held-out issue's case: a 10-scene and a 5-scene world of the same seed. Every scene
    name they share carries the same samples and boxes, and sits in the same split, so weights
    trained on one world's train split never see the other's val or test scenes.
    """
    small, large = tmp_path / "w5", tmp_path / "w10"
    base = dict(samples_per_scene=2, seed=7, tables_only=True)
    generate(small, SynthConfig(scenes=5, **base))
    generate(large, SynthConfig(scenes=10, splits=(5, 3, 2), **base))
    a, b = _scene_content(small), _scene_content(large)
    shared = set(a) & set(b)
    assert len(shared) == 5 and all(a[name] == b[name] for name in shared)
    split_a, split_b = (json.loads((r / "splits.json").read_text()) for r in (small, large))
    where = lambda splits: {n: k for k, names in splits.items() for n in names}  # noqa: E731
    assert all(where(split_a)[n] == where(split_b)[n] for n in shared)
    # A scene's content depends on its name: another name draws another scene.
    sizes = {name: sorted(tuple(x[3]) for x in rows if x[0] == "ann") for name, rows in a.items()}
    names = sorted(a)
    assert sizes[names[0]] != sizes[names[1]]


def test_test_scene_overrides_change_test_scenes_only(tmp_path):
    """--test-samples-per-scene / --test-tail-boost: test scenes get their own keyframe count and
    class frequencies; train and val scenes are those of the world without the overrides (so
    weights trained on one stay held out from the other's val and test).
    """
    plain, boosted = tmp_path / "plain", tmp_path / "boosted"
    base = dict(scenes=6, splits=(2, 1, 3), samples_per_scene=4, seed=3, tables_only=True)
    generate(plain, SynthConfig(**base))
    generate(boosted, SynthConfig(**base, test_samples_per_scene=2, test_tail_boost=0.2))
    a, b = _scene_content(plain), _scene_content(boosted)
    splits = json.loads((boosted / "splits.json").read_text())
    assert splits == json.loads((plain / "splits.json").read_text())
    for name in splits["train"] + splits["val"]:
        assert a[name] == b[name], name
    for name in splits["test"]:
        assert sum(row[0] == "sample" for row in b[name]) == 2 and sum(row[0] == "sample" for row in a[name]) == 4

    # flatter frequencies: cars make up less of the test scenes' objects than without the boost
    def car_share(root: Path) -> float:
        tables = {
            n: json.loads((root / "v1.0-mini" / f"{n}.json").read_text())
            for n in ("scene", "sample", "sample_annotation", "instance", "category")
        }
        test_scenes = {s["token"] for s in tables["scene"] if s["name"] in splits["test"]}
        test_samples = {s["token"] for s in tables["sample"] if s["scene_token"] in test_scenes}
        instances = {a["instance_token"] for a in tables["sample_annotation"] if a["sample_token"] in test_samples}
        names = {c["token"]: c["name"] for c in tables["category"]}
        cats = [names[i["category_token"]] for i in tables["instance"] if i["token"] in instances]
        return cats.count("vehicle.car") / len(cats)

    assert car_share(boosted) < 0.5 * car_share(plain)
    assert SynthConfig(**base, test_tail_boost=0.5).for_split("train") == SynthConfig(**base, test_tail_boost=0.5)
    test_cfg = SynthConfig(**base, test_samples_per_scene=2, test_tail_boost=0.5).for_split("test")
    assert (test_cfg.samples_per_scene, test_cfg.tail_boost) == (2, 0.5)


@pytest.mark.parity
def test_devkit_loads_synthetic_world_and_gt_matches(synth_root):
    """The official NuScenes class loads the world; our GT export equals its load_gt box for box."""
    import_devkit_nuscenes()
    from nuscenes.eval.common.loaders import load_gt
    from nuscenes.eval.detection.data_classes import DetectionBox
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.splits import create_splits_scenes

    nusc = NuScenes("v1.0-mini", str(synth_root), verbose=False)
    # The world's test scenes are the devkit's own test scenes (and it loads them).
    ours_test = json.loads((synth_root / "splits.json").read_text())["test"]
    assert ours_test and set(ours_test) <= set(create_splits_scenes()["test"])
    assert set(ours_test) <= {s["name"] for s in nusc.scene}
    theirs = load_gt(nusc, "mini_val", DetectionBox, verbose=False)
    ds = NuScenesDataset(synth_root, "v1.0-mini")
    ours = ds.gt_tables(ds.split_samples("mini_val"), "nuscenes").gt
    assert list(theirs.sample_tokens) == list(ours.samples)
    their_boxes = theirs.all
    assert len(their_boxes) == len(ours) > 40
    tokens = ours.col("sample_token")
    for i, box in enumerate(their_boxes):
        assert box.sample_token == tokens[i]
        assert box.detection_name == ours.col("label")[i]
        np.testing.assert_allclose(box.translation, [ours.col(c)[i] for c in "xyz"], atol=1e-9)
        np.testing.assert_allclose(box.size, [ours.col(c)[i] for c in ("width", "length", "height")], rtol=1e-6)
        np.testing.assert_allclose(box.rotation, [ours.col(c)[i] for c in ("qw", "qx", "qy", "qz")], atol=1e-12)
        np.testing.assert_allclose(box.velocity, [ours.col("vx")[i], ours.col("vy")[i]], rtol=1e-6, atol=1e-6)
        assert box.num_pts == ours.col("num_lidar_pts")[i] + ours.col("num_radar_pts")[i]
        assert box.attribute_name == (ours.col("attribute")[i] or "")


@pytest.mark.slow
def test_class_frequencies_are_long_tailed():
    from lt3d.data.synth.world import make_scene
    from lt3d.taxonomy import load_taxonomy

    tax = load_taxonomy("nuscenes-lt3d")
    cfg = SynthConfig(scenes=1)
    counts = {c: 0 for c in tax.classes}
    for i in range(150):
        for inst in make_scene(cfg, i, f"s{i}").instances:
            if inst.cls in counts:
                counts[inst.cls] += 1
    mean = {g: np.mean([counts[c] for c in members]) for g, members in tax.groups.items()}
    assert mean["Many"] > 5 * mean["Medium"] > 5 * mean["Few"] > 0
    assert min(counts[c] for c in tax.groups["Few"]) > 0


@pytest.mark.slow
def test_gt_and_render_commands(synth_root, run_cli, tmp_path):
    code, out, err = run_cli("gt", "--dataroot", synth_root, "--split", "val", "-o", tmp_path / "gt")
    assert code == 0, err
    assert {p.name for p in (tmp_path / "gt").iterdir()} >= {"gt.parquet", "frames.parquet", "cameras.parquet"}
    code, out, err = run_cli(
        "eval",
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "gt" / "gt.parquet",
        "-o",
        tmp_path / "ev",
        "--no-plots",
        "-q",
    )
    assert code == 1 and "missing column 'score'" in err  # GT has no scores: a clear error
    assert all(ln.startswith("error: ") for ln in error_lines(err)) and not (tmp_path / "ev").exists()
    ds = NuScenesDataset(synth_root, "v1.0-mini")
    token = ds.split_samples("val")[0]
    code, out, err = run_cli(
        "render", "--dataroot", synth_root, "--sample", token, "--gt", tmp_path / "gt", "-o", tmp_path / "r.png"
    )
    assert code == 0, err
    code, out, err = run_cli("render", "--dataroot", synth_root, "--sample", token, "-o", tmp_path / "bare.png")
    assert code == 0, err
    # An ego-frame prediction table on a global-frame dataroot is refused (hardening §3), nothing drawn.
    from dataclasses import replace

    from lt3d.data.render import render_sample
    from lt3d.errors import LT3DError
    from lt3d.tables import read_parquet
    from lt3d.tables.schema import Frame

    ego = replace(read_parquet(tmp_path / "gt" / "gt.parquet"), frame=Frame.EGO)
    with pytest.raises(LT3DError, match="render: the ego table is in the ego frame"):
        render_sample(ds, token, tmp_path / "ego.png", preds=[("ego", ego)])
    assert not (tmp_path / "ego.png").exists()
    with_gt, bare = cv2.imread(str(tmp_path / "r.png")), cv2.imread(str(tmp_path / "bare.png"))
    assert with_gt.shape[1] > 1000
    # The GT boxes are drawn in their class colours (tab20): --gt adds thousands of pixels near
    # car's colour (the camera images themselves hold some: rendered objects of similar hue).
    import matplotlib

    gt_labels = set(pq.read_table(tmp_path / "gt" / "gt.parquet").column("label").to_pylist())
    assert "car" in gt_labels
    car_bgr = (
        np.array(matplotlib.colormaps["tab20"](load_taxonomy("nuscenes-lt3d").classes.index("car"))[:3][::-1]) * 255
    )

    def near_car(img):
        return int((np.abs(img.astype(float) - car_bgr).max(axis=2) < 40).sum())

    assert near_car(with_gt) - near_car(bare) > 2000, (near_car(with_gt), near_car(bare))
    code, _, err = run_cli("synth", "-o", synth_root)
    assert code == 1 and "not empty" in err
    code, _, err = run_cli("gt", "--dataroot", synth_root, "--split", "nope", "-o", tmp_path / "g2")
    assert code == 1 and "unknown split 'nope'" in err and not (tmp_path / "g2").exists()
    # A taxonomy that maps none of the dataset's categories is refused, not an empty export.
    code, _, err = run_cli("gt", "--dataroot", synth_root, "--split", "val", "--taxonomy", "av2", "-o", tmp_path / "g3")
    assert code == 1 and "taxonomy 'av2' maps none of the" in err and not (tmp_path / "g3").exists(), err


def test_real_nuscenes_keyframe_lidar(nusc_infos):
    """The real keyframe's .pcd.bin with the real GT: points inside boxes vs num_lidar_pts."""
    from lt3d.data.mmdet3d_infos import read_infos

    info = json.loads(nusc_infos.read_text())["data_list"][0]
    points = np.fromfile(nusc_infos.parent / info["lidar_points"]["lidar_path_rel"], np.float32).reshape(-1, 5)
    assert points.shape == (34688, 5)
    tables = read_infos(nusc_infos)
    lidar2global = np.array(info["ego2global"]) @ np.array(info["lidar_points"]["lidar2ego"])
    xyz = points[:, :3].astype(np.float64) @ lidar2global[:3, :3].T + lidar2global[:3, 3]
    gt = tables.gt
    centre = np.stack([gt.col(c) for c in "xyz"], 1)
    lwh = np.stack([gt.col(c) for c in ("length", "width", "height")], 1)
    counted = points_in_boxes(xyz, centre, lwh, gt.col("yaw").astype(np.float64)).sum(axis=0)
    exact = np.mean(counted == gt.col("num_lidar_pts"))
    assert exact > 0.85 and np.mean(np.abs(counted - gt.col("num_lidar_pts")) <= 2) > 0.95


@pytest.mark.slow
def test_real_av2_logs(av2_root, run_cli, tmp_path):
    from lt3d.data.av2 import AV2Dataset
    from lt3d.geometry import quat_to_matrix
    from lt3d.tables.table import table_quaternions

    ds = AV2Dataset(av2_root / "sensor", "val")
    tables = ds.gt_tables()
    assert tables.gt.frame.value == "ego" and len(tables.frames) == 312
    assert tables.cameras is not None and len(tables.cameras) == 156 * 9  # one calibrated log
    for log in ds.logs:
        for ts in ds.lidar_timestamps(log):
            token = f"{log}:{ts}"
            pts = ds.lidar_points(token).astype(np.float64)
            gt = tables.gt.filter(tables.gt.col("sample_token") == token)
            rot = quat_to_matrix(table_quaternions(gt))
            centre = np.stack([gt.col(c) for c in "xyz"], 1)
            half = np.stack([gt.col(c) for c in ("length", "width", "height")], 1) / 2
            counted = [
                int(np.all(np.abs((pts[:, :3] - centre[i]) @ rot[i]) <= half[i], axis=1).sum()) for i in range(len(gt))
            ]
            np.testing.assert_array_equal(counted, gt.col("num_lidar_pts"))  # exact, every cuboid
    code, _, err = run_cli("gt", "--av2-root", av2_root / "sensor", "--split", "val", "-o", tmp_path / "av2gt")
    assert code == 0, err
    # Without --protocol: the feather's AV2 labels pick av2-lt3d (#28), and the toy detections,
    # which belong to fake logs, are refused as samples the GT lacks.
    code, out, err = run_cli(
        "eval",
        "--gt",
        tmp_path / "av2gt",
        "--pred",
        av2_root / "eval_toy" / "detections.feather",
        "-o",
        tmp_path / "ev",
        "--no-plots",
        "-q",
    )
    assert code == 1 and "not in the ground truth" in err
    assert "eval: protocol av2-lt3d (the predictions use AV2 classes" in out
    # The GT as predictions (with scores), without --protocol: an AV2 GT_DIR picks av2-lt3d, and the
    # console leads with av2's own metrics, with no NDS built from AVE/AAE placeholders.
    from lt3d.tables import read_parquet, write_parquet

    gt = read_parquet(tmp_path / "av2gt" / "gt.parquet")
    gt = gt.filter(gt.col("num_lidar_pts") > 0)  # the evaluated GT (a copy of an empty cuboid is an FP)
    write_parquet(gt.with_column("score", np.linspace(1.0, 0.5, len(gt))), tmp_path / "pred.parquet")
    code, out, err = run_cli(
        "eval", "--gt", tmp_path / "av2gt", "--pred", tmp_path / "pred.parquet", "-o", tmp_path / "ev2", "--no-plots"
    )
    assert code == 0, err
    summary = json.loads((tmp_path / "ev2" / "metrics_summary.json").read_text())
    assert summary["cfg"]["name"] == "av2-lt3d"
    assert "AV2 metrics (av2-api's definitions)" in out and "\nNDS:" not in out and "mAOE" not in out
    present = [
        c for c, row in summary["av2"].items() if c != "AVERAGE_METRICS" and summary["lt3d"]["num_gt"].get(c, 0) > 0
    ]
    assert len(present) == 12 and all(summary["av2"][c]["AP"] == 1.0 for c in present)  # GT finds itself


def test_lt3d_gt_dir_evaluates_under_the_10_class_protocol(synth_root):
    """A GT_DIR exported with the 18 LT3D classes keeps the raw category, so the nuscenes protocol
    remaps it to the devkit's 10 classes (adult/child/police/worker -> pedestrian, rare ones dropped).
    """
    from lt3d.eval import evaluate

    ds = NuScenesDataset(synth_root, "v1.0-mini")
    samples = ds.split_samples("all")
    lt3d_tables = ds.gt_tables(samples, "nuscenes-lt3d")
    nus_gt = ds.gt_tables(samples, "nuscenes").gt
    has_points = (nus_gt.col("num_lidar_pts") + nus_gt.col("num_radar_pts")) > 0
    pred = nus_gt.filter(has_points)
    pred = pred.with_column("score", np.linspace(1.0, 0.1, len(pred)))
    summary = evaluate(
        lt3d_tables.gt, pred, "nuscenes", frames=lt3d_tables.frames, bike_racks=lt3d_tables.bike_racks
    ).summary
    present = [c for c, n in summary["lt3d"]["num_gt"].items() if n > 0]
    assert "pedestrian" in present
    assert all(summary["mean_dist_aps"][c] == pytest.approx(1.0) for c in present)


def test_reader_on_real_nuscenes_schema_tables(tmp_path):
    """Real nuScenes-schema tables (one Lyft sample): token joins, LiDAR rows without width/height."""
    from helpers import SHARED_REAL, require_shared

    from lt3d.taxonomy import taxonomy_from_dict

    root = require_shared(SHARED_REAL / "lyft_nuscenes_schema")
    ds = NuScenesDataset(root, "v1.01-train")
    tokens = ds.split_samples("all")
    assert len(tokens) == 1
    tax = taxonomy_from_dict(
        {
            "name": "lyft-car",
            "classes": ["car"],
            "hierarchy": {"vehicle": ["car"]},
            "class_range_m": {"car": 50},
            "category_map": {"car": "car"},
        },
        "test",
    )
    tables = ds.gt_tables(tokens, tax)
    assert len(tables.gt) == 4 and set(tables.gt.col("label")) == {"car"}
    cams = tables.cameras
    assert len(cams) == 6 and set(cams.col("width")) == {1920} and set(cams.col("height")) == {1080}
    assert abs(tables.frames.col("ego_x")[0]) > 0  # the LIDAR_TOP keyframe's ego pose was joined


def test_sweeps_stay_within_one_keyframe_interval(world):
    """A world written with 3 sweeps per keyframe gives at most 3 sweeps, never earlier keyframes."""
    ds = NuScenesDataset(world, "v1.0-mini")
    tokens = ds.split_samples("all")
    later = tokens[2]  # a keyframe with earlier keyframes before it in its scene
    lags = np.unique(ds.lidar_points(later, nsweeps=10)[:, 4])
    np.testing.assert_allclose(lags, [0.0, 0.05, 0.1], atol=1e-6)
    assert ds.sweeps_available(later) == 3


def test_gt_in_the_lidar_frame_maps_back_to_the_global_boxes(world):
    from lt3d.geometry import box_corners
    from lt3d.taxonomy import load_taxonomy

    ds = NuScenesDataset(world, "v1.0-mini")
    token = ds.split_samples("val")[1]
    lidar = ds.gt_boxes_lidar(token, load_taxonomy("nuscenes-lt3d"))
    gt = ds.gt_tables([token]).gt
    assert len(lidar.boxes) == len(gt) > 10
    pose = ds.lidar_to_global(token)
    b = lidar.boxes.astype(np.float64)
    corners_lidar = box_corners(b[:, :3], b[:, 3:6], b[:, 6])
    corners_global = corners_lidar @ pose[:3, :3].T + pose[:3, 3]
    expected = box_corners(
        np.column_stack([gt.col("x"), gt.col("y"), gt.col("z")]),
        np.column_stack([gt.col("length"), gt.col("width"), gt.col("height")]),
        gt.col("yaw"),
    )
    np.testing.assert_allclose(corners_global, expected, atol=1e-3)
    vel_global = np.column_stack([b[:, 7:9], np.zeros(len(b))]) @ pose[:3, :3].T
    ok = np.isfinite(gt.col("vx"))
    np.testing.assert_allclose(vel_global[ok, :2], np.column_stack([gt.col("vx"), gt.col("vy")])[ok], atol=1e-4)


def test_tables_only_world_has_the_same_tables_and_no_sensor_files(synth_root, tmp_path):
    """--tables-only (scale benchmarks): same scenes, samples, boxes and poses as the full world;
    LiDAR keyframes only, no files; num_lidar_pts estimated without rays, close to the cast counts
    for boxes the full world sees unoccluded.
    """
    from dataclasses import replace

    root = tmp_path / "tables"
    generate(root, replace(SMALL, tables_only=True))
    assert not (root / "samples").exists() and not (root / "sweeps").exists()
    load = lambda r, name: json.loads((r / "v1.0-mini" / f"{name}.json").read_text())  # noqa: E731
    assert load(root, "sample") == load(synth_root, "sample")
    full = {a["token"]: a for a in load(synth_root, "sample_annotation")}
    fast = {a["token"]: a for a in load(root, "sample_annotation")}
    assert fast.keys() == full.keys()
    for key in ("translation", "size", "rotation", "instance_token", "attribute_tokens"):
        assert all(fast[t][key] == full[t][key] for t in full), key
    lidar_rows = [r for r in load(root, "sample_data") if "LIDAR_TOP" in r["filename"]]
    assert len(lidar_rows) == len(load(root, "sample")) and all(r["is_key_frame"] for r in lidar_rows)
    unoccluded = [t for t in full if full[t]["visibility_token"] == "4" and full[t]["num_lidar_pts"] >= 20]
    cast = np.array([full[t]["num_lidar_pts"] for t in unoccluded], float)
    estimate = np.array([fast[t]["num_lidar_pts"] for t in unoccluded], float)
    assert len(unoccluded) >= 20
    assert np.corrcoef(np.log(cast), np.log(estimate + 1))[0, 1] > 0.8
    assert 0.5 < np.median(estimate / cast) < 2.0
    # Our reader loads it (the GT export needs no sensor file).
    ds = NuScenesDataset(root, "v1.0-mini")
    assert len(ds.split_samples("val")) == len(NuScenesDataset(synth_root, "v1.0-mini").split_samples("val"))


@pytest.mark.parametrize("command", ["gt", "render", "detect"])
def test_dataroot_errors_name_the_real_cause(tmp_path, run_cli, command):
    """'pass --version' was the answer to a dataroot that does not exist, or is not one."""
    extra = {
        "gt": ["gt", "-o", tmp_path / "g"],
        "render": ["render", "--sample", "x", "-o", tmp_path / "r.png"],
        "detect": [
            "detect",
            "centerpoint",
            "--checkpoint",
            "synth-tiny",
            "--split",
            "val",
            "-o",
            tmp_path / "d.parquet",
        ],
    }[command]
    (tmp_path / "empty").mkdir()
    for root, message in (
        (tmp_path / "missing", "no such dataroot folder"),
        (tmp_path / "empty", "not a nuScenes-format dataroot (no v1.0-* folder"),
    ):
        code, _, err = run_cli(*extra, "--dataroot", root)
        assert code == 1 and f"{root}: {message}" in err and "--version" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_a_scene_list_naming_an_unknown_scene_is_refused(synth_root, run_cli, tmp_path):
    """One typo in a user's scene list used to shrink the split silently."""
    ds = NuScenesDataset(synth_root, "v1.0-mini")
    known = ds.scene_name[0]
    (tmp_path / "scenes.txt").write_text(f"{known}\nscene-typo\n")
    code, _, err = run_cli("gt", "--dataroot", synth_root, "--split", tmp_path / "scenes.txt", "-o", tmp_path / "g")
    assert code == 1 and f"{tmp_path / 'scenes.txt'}: 1 of the 2 scene(s) asked for are not in" in err, err
    assert "scene-typo" in err
    assert not (tmp_path / "g").exists()
    (tmp_path / "scenes.txt").write_text(f"{known}\n")
    code, out, err = run_cli("gt", "--dataroot", synth_root, "--split", tmp_path / "scenes.txt", "-o", tmp_path / "g")
    n = sum(1 for s in ds.sample_scene if ds.scene_name[s] == known)
    assert code == 0 and f"{n} samples" in out, (out, err)


@pytest.mark.parametrize(
    "table, row, edit, message",
    [
        ("sample_data", 3, lambda r: r.pop("token"), "missing required field `token` - at `$[3]`"),
        ("sample_annotation", 5, lambda r: r.update(translation=[1.0, 2.0]), "at `$[5].translation`"),
        ("ego_pose", 0, lambda r: r.update(rotation="north"), "at `$[0].rotation`"),
        (
            "sample_annotation",
            2,
            lambda r: r.update(attribute_tokens=["a", "b"]),
            "1 annotation(s) have more than one attribute: ",
        ),
        ("sample", None, None, "not a readable JSON table"),
    ],
)
def test_a_malformed_nuscenes_table_is_one_line_naming_file_and_row(
    synth_root, run_cli, tmp_path, table, row, edit, message
):
    """A record without a field the reader needs (or of the wrong shape) used to be a KeyError
    traceback; now the decoder names the file and the row.
    """
    import shutil

    root = tmp_path / "world"
    shutil.copytree(synth_root / "v1.0-mini", root / "v1.0-mini")
    path = root / "v1.0-mini" / f"{table}.json"
    if edit is None:
        path.write_text(path.read_text()[:-20])  # truncated
    else:
        records = json.loads(path.read_text())
        edit(records[row])
        path.write_text(json.dumps(records))
    code, _, err = run_cli("gt", "--dataroot", root, "--split", "val", "-o", tmp_path / "g")
    assert (
        code == 1
        and len(error_lines(err)) == 1
        and error_lines(err)[0].startswith(f"error: {path}: ")
        and message in err
    ), err
    assert not (tmp_path / "g").exists()


def test_chunked_annotation_reading_equals_reading_the_table_whole(synth_root, tmp_path):
    """sample_annotation is decoded a chunk at a time; any chunk size gives the records of one
    whole decode, and a file whose strings hold braces (cuts inside a string) falls back to it.
    """
    from lt3d.data.nuscenes_records import load_columns, load_table

    table_root = synth_root / "v1.0-mini"
    whole = load_table(table_root, "sample_annotation")
    fields = ("token", "translation", "prev", "attribute_tokens", "num_lidar_pts", "visibility_token")
    for chunk_bytes in (1, 700, 5000, 1 << 20):
        cols = load_columns(table_root, "sample_annotation", {f: list for f in fields}, chunk_bytes=chunk_bytes)
        for f in fields:
            assert [v for part in cols[f] for v in part] == [getattr(r, f) for r in whole], (chunk_bytes, f)
        assert chunk_bytes == 1 << 20 or len(cols["token"]) > 1  # it did cut
    records = json.loads((table_root / "sample_annotation.json").read_text())
    for r in records[::7]:
        r["visibility_token"] = '},{"x": 1}'  # a cut here lands inside a string
    odd = tmp_path / "v1.0-mini"
    odd.mkdir()
    (odd / "sample_annotation.json").write_text(json.dumps(records, indent=2))
    cols = load_columns(odd, "sample_annotation", {"token": list, "visibility_token": list}, chunk_bytes=300)
    assert [v for part in cols["visibility_token"] for v in part] == [r["visibility_token"] for r in records]
    assert [v for part in cols["token"] for v in part] == [r["token"] for r in records]


def test_gc_paused_pauses_and_restores_the_collector_state():
    import gc

    from lt3d.data.nuscenes_records import gc_paused

    was = gc.isenabled()
    try:
        for start in (True, False):
            gc.enable() if start else gc.disable()
            with gc_paused():
                assert not gc.isenabled()
            assert gc.isenabled() is start
            with pytest.raises(ZeroDivisionError), gc_paused():
                _ = 1 / 0
            assert gc.isenabled() is start
    finally:
        gc.enable() if was else gc.disable()


def test_synth_splits_option(tmp_path, run_cli):
    code, out, err = run_cli(
        "synth", "-o", tmp_path / "w", "--splits", "2,1,1", "--samples-per-scene", 1, "--tables-only", "--workers", 0
    )
    assert code == 0, err
    assert "2 train / 1 val / 1 test" in out
    splits = json.loads((tmp_path / "w" / "splits.json").read_text())
    assert [len(splits[k]) for k in ("train", "val", "test")] == [2, 1, 1]
    for bad, needle in (
        (("--splits", "2,1"), "three scene counts"),
        (("--splits", "0,1,1"), "three scene counts"),
        (("--splits", "2,1,1", "--scenes", 5), "sums to 4 scenes, not --scenes 5"),
        (("--scenes", 3, "--test-fraction", 1.5), "--test-fraction"),
    ):
        code, _, err = run_cli("synth", "-o", tmp_path / "bad", *bad, "--tables-only")
        assert code == 1 and needle in err and len(error_lines(err)) == 1, err
        assert not (tmp_path / "bad").exists()

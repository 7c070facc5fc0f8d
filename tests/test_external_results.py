"""External results: plausible-but-wrong numbers refused or said — 2D boxes on another
pixel scale, boxes no camera can see, the nuScenes JSON meta, the evidence a stage used, the
lt3d-lf preset's origin, AV2's placeholders.
"""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from helpers import error_lines


def _scaled(src, dst, factor: float):
    data = pq.read_table(src)
    for c in ("x1", "y1", "x2", "y2"):
        data = data.set_column(
            data.column_names.index(c), c, pa.array((data.column(c).to_numpy() * factor).astype(np.float32))
        )
    pq.write_table(data, dst)
    return dst


@pytest.mark.parametrize("command", ["rescore", "latefuse", "calibrate"])
def test_2d_boxes_on_another_pixel_scale_are_refused(command, small_tables, tmp_path, run_cli):
    """A full-resolution 2D table against quarter-size cameras used to rescore every box down and
    leave the mAP where it was: refused, naming the camera and the sizes.
    """
    t = small_tables
    big = _scaled(t / "b2d.parquet", tmp_path / "b2d_x4.parquet", 4.0)
    args = {
        "rescore": ["rescore"],
        "latefuse": ["latefuse", "--preset", "lt3d-lf"],
        "calibrate": ["calibrate", "--gt", t / "gt"],
    }[command]
    out = tmp_path / ("c.json" if command == "calibrate" else "o.parquet")
    code, _, err = run_cli(
        *args, "--lidar", t / "lidar.parquet", "--boxes2d", big, "--cameras", t / "gt" / "cameras.parquet", "-o", out
    )
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "pixel scales" in lines[0] and "CAM_" in lines[0], err
    assert "x the image size" in lines[0] and not out.exists()
    # the boxes as they are pass the check
    code, _, err = run_cli(
        *args,
        "--lidar",
        t / "lidar.parquet",
        "--boxes2d",
        t / "b2d.parquet",
        "--cameras",
        t / "gt" / "cameras.parquet",
        "-o",
        out,
        "-q",
    )
    assert code == 0, err


def test_boxes_of_a_log_without_cameras_are_warned_about_and_counted(av2_root, tmp_path, run_cli):
    """On the real AV2 logs one log has no calibration: its boxes used to come out 'unchanged' and be
    evaluated beside rescored ones. Now: one warning line naming the log, and counted as
    no_camera, apart from unchanged.
    """
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.fusion import Evidence, Rescore
    from lt3d.tables.gt_dir import read_gt_dir

    code, _, err = run_cli("gt", "--av2-root", av2_root / "sensor", "--split", "val", "-o", tmp_path / "gt")
    assert code == 0, err
    gt = read_gt_dir(tmp_path / "gt")
    lidar = gt.gt.with_column("score", np.full(len(gt.gt), 0.5, np.float32))
    b2d = project_gt_2d(gt.gt, gt.cameras)
    b2d = b2d.with_column("score", np.full(len(b2d), 0.9, np.float32))
    pq_path = tmp_path / "lidar.parquet"
    from lt3d.tables.io import write_parquet

    write_parquet(lidar, pq_path)
    write_parquet(b2d, tmp_path / "b2d.parquet")
    code, out, err = run_cli(
        "rescore",
        "--lidar",
        pq_path,
        "--boxes2d",
        tmp_path / "b2d.parquet",
        "--cameras",
        tmp_path / "gt" / "cameras.parquet",
        "-o",
        tmp_path / "r.parquet",
    )
    assert code == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    no_cam_log = "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"
    assert len(warnings) == 1 and no_cam_log in warnings[0] and "no camera rows" in warnings[0], err
    n_log = int(np.sum([t.startswith(no_cam_log) for t in lidar.col("sample_token")]))
    with pytest.warns(Warning, match="no camera rows"):
        result = Rescore()(lidar, Evidence(boxes2d=b2d, cameras=gt.cameras))
    totals = result.summaries[0].totals()
    assert totals["no_camera"] == n_log > 1000 and totals["up"] > 0
    assert sum(totals.values()) == len(lidar)


def test_nuscenes_json_meta_follows_the_provenance(small_tables, tmp_path, run_cli):
    """The meta block was hard-coded to use_lidar true, use_camera false, for FCOS3D exports and
    fused tables too.
    """
    from lt3d.convert.nuscenes_json import modality_meta

    assert modality_meta(({"tool": "detect", "detector": "fcos3d", "modality": "camera"},)) == {
        "use_camera": True,
        "use_lidar": False,
        "use_radar": False,
        "use_map": False,
        "use_external": False,
    }
    assert modality_meta(({"tool": "detect", "detector": "centerpoint"}, {"stage": "rescore"}))["use_camera"]
    assert modality_meta(({"tool": "detect", "detector": "centerpoint"},)) == {
        "use_camera": False,
        "use_lidar": True,
        "use_radar": False,
        "use_map": False,
        "use_external": False,
    }
    assert modality_meta(())["use_lidar"] and not modality_meta(())["use_camera"]
    t = small_tables
    code, _, err = run_cli(
        "rescore",
        "--lidar",
        t / "lidar.parquet",
        "--boxes2d",
        t / "b2d.parquet",
        "--cameras",
        t / "gt" / "cameras.parquet",
        "-o",
        tmp_path / "fused.json",
        "-q",
    )
    assert code == 0, err
    assert json.loads((tmp_path / "fused.json").read_text())["meta"]["use_camera"] is True


def test_rescore_records_the_evidence_it_used(small_tables):
    from lt3d.fusion import Evidence, Rescore
    from lt3d.tables.gt_dir import read_gt_dir
    from lt3d.tables.io import read_parquet

    t = small_tables
    gt = read_gt_dir(t / "gt")
    lidar, rgb, b2d = (read_parquet(t / f"{n}.parquet") for n in ("lidar", "rgb", "b2d"))
    both = Rescore()(lidar, Evidence(rgb=rgb, boxes2d=b2d, cameras=gt.cameras)).table
    assert both.provenance[-1]["evidence_used"] == "boxes2d"
    rgb_only = Rescore()(lidar, Evidence(rgb=rgb, cameras=gt.cameras)).table
    assert rgb_only.provenance[-1]["evidence_used"].startswith("rgb")


def test_the_lt3d_lf_preset_says_where_its_factors_come_from(small_tables, tmp_path, run_cli):
    t = small_tables
    code, _, err = run_cli(
        "latefuse",
        "--lidar",
        t / "lidar.parquet",
        "--boxes2d",
        t / "b2d.parquet",
        "--cameras",
        t / "gt" / "cameras.parquet",
        "--preset",
        "lt3d-lf",
        "-o",
        tmp_path / "l.parquet",
        "-q",
    )
    assert code == 0 and "tuned on real nuScenes val" in err, err


def test_av2_reports_no_nds_and_no_placeholder_errors(av2_root, tmp_path, run_cli):
    code, _, err = run_cli("gt", "--av2-root", av2_root / "sensor", "--split", "val", "-o", tmp_path / "gt")
    assert code == 0, err
    data = pq.read_table(tmp_path / "gt" / "gt.parquet")
    pq.write_table(data.append_column("score", pa.array(np.ones(data.num_rows, np.float32))), tmp_path / "p.parquet")
    code, out, err = run_cli(
        "eval", "--gt", tmp_path / "gt", "--pred", tmp_path / "p.parquet", "-o", tmp_path / "r", "--no-plots"
    )
    assert code == 0, err
    rows = [line for line in out.splitlines() if line.startswith("│ REGULAR_VEHICLE")]
    assert rows and rows[0].count("n/a") == 2 and "1.000 │ 1.000" not in rows[0], out
    from lt3d.eval import evaluate
    from lt3d.tables.gt_dir import read_gt_dir
    from lt3d.tables.io import read_parquet

    gt = read_gt_dir(tmp_path / "gt")
    report = evaluate(gt.gt, read_parquet(tmp_path / "p.parquet"), "av2-lt3d", frames=gt.frames)
    assert "NDS" not in repr(report) and "mAP" in repr(report)


def test_rescore_with_coco_results_and_nuscenes_file_names_equals_parquet(world, tmp_path, run_cli):
    """What mmdetection writes: a COCO results list whose images file names each image by its
    nuScenes path (samples/CAM_*/...jpg), no sample tokens. With --image-map it resolves through
    cameras.parquet's image_path and rescores exactly as the same boxes in Parquet do.
    """
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.tables.gt_dir import read_gt_dir
    from lt3d.tables.io import read_parquet, write_parquet

    code, _, err = run_cli("gt", "--dataroot", world, "--split", "val", "-o", tmp_path / "gt")
    assert code == 0, err
    gt = read_gt_dir(tmp_path / "gt")
    lidar = gt.gt.with_column("score", np.linspace(0.2, 0.9, len(gt.gt)).astype(np.float32))
    write_parquet(lidar, tmp_path / "lidar.parquet")
    rng = np.random.default_rng(0)
    b2d = project_gt_2d(gt.gt, gt.cameras)
    b2d = b2d.with_column("score", rng.uniform(0.3, 1.0, len(b2d)).astype(np.float32))
    write_parquet(b2d, tmp_path / "b2d.parquet")
    paths = dict(zip(zip(gt.cameras.col("sample_token"), gt.cameras.col("camera")), gt.cameras.col("image_path")))
    keys = sorted(set(zip(b2d.col("sample_token"), b2d.col("camera"))))
    image_id = {k: 10 + i for i, k in enumerate(keys)}
    from lt3d.taxonomy import load_taxonomy

    classes = load_taxonomy("nuscenes-lt3d").classes
    raw = {v: k for k, v in load_taxonomy("nuscenes-lt3d").category_map.items()}
    images = {
        "images": [
            {"id": i, "file_name": "samples/" + str(paths[k]).split("/samples/")[1]} for k, i in image_id.items()
        ],
        "categories": [{"id": j + 1, "name": raw.get(c, c)} for j, c in enumerate(classes)],
    }
    (tmp_path / "images.json").write_text(json.dumps(images))
    x1, y1, x2, y2 = (b2d.col(c).astype(float) for c in ("x1", "y1", "x2", "y2"))
    results = [
        {
            "image_id": image_id[(t, c)],
            "category_id": classes.index(lab) + 1,
            "bbox": [float(x1[i]), float(y1[i]), float(x2[i] - x1[i]), float(y2[i] - y1[i])],
            "score": float(b2d.col("score")[i]),
        }
        for i, (t, c, lab) in enumerate(zip(b2d.col("sample_token"), b2d.col("camera"), b2d.col("label")))
    ]
    (tmp_path / "results.json").write_text(json.dumps(results))
    base = ["rescore", "--lidar", tmp_path / "lidar.parquet", "--cameras", tmp_path / "gt", "-q"]
    code, _, err = run_cli(*base, "--boxes2d", tmp_path / "b2d.parquet", "-o", tmp_path / "a.parquet")
    assert code == 0, err
    code, _, err = run_cli(
        *base,
        "--boxes2d",
        tmp_path / "results.json",
        "--image-map",
        tmp_path / "images.json",
        "-o",
        tmp_path / "b.parquet",
    )
    assert code == 0, err
    a, b = read_parquet(tmp_path / "a.parquet"), read_parquet(tmp_path / "b.parquet")
    assert np.array_equal(a.col("score"), b.col("score"))
    assert not np.array_equal(a.col("score"), lidar.col("score"))  # rescoring changed something
    # without the image map the images cannot be placed: one line, naming the option this command has
    code, _, err = run_cli(*base, "--boxes2d", tmp_path / "results.json", "-o", tmp_path / "c.parquet")
    assert code == 1 and "--image-map" in err and not (tmp_path / "c.parquet").exists()


def test_read_report_round_trip_and_the_long_table(tmp_path):
    import lt3d
    from lt3d.sim.cases import make_case

    case = make_case(n_samples=20, seed=4)
    report = lt3d.evaluate(
        case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, bike_racks=case.bike_racks, bootstrap=20, details=True
    )
    report.write(tmp_path / "r")
    again = lt3d.read_report(tmp_path / "r")
    assert json.dumps(again.summary) == json.dumps(report.summary)
    assert set(again.details) == set(report.details)
    key = next(iter(report.details))
    assert np.array_equal(again.details[key].precision, report.details[key].precision)
    assert repr(again) == repr(report)
    np.testing.assert_array_equal(again.ci("All"), report.ci("All"))
    np.testing.assert_equal(again.table().to_pydict(), report.table().to_pydict())  # NaN == NaN here
    assert again.box_details.num_rows == report.box_details.num_rows
    assert again.config.lca_levels == report.config.lca_levels
    long = again.table(long=True).to_pylist()
    # one row per figure; the oracle is the summary itself
    car_ap = [r["value"] for r in long if r["class"] == "car" and r["lca"] == 2 and r["metric"] == "ap"]
    assert car_ap == [pytest.approx(np.mean(list(report.summary["lt3d"]["lca_aps"]["2"]["car"].values())))]
    assert {type(r["lca"]) for r in long} == {int} and {r["lca"] for r in long} == {0, 1, 2}
    assert any(r["metric"] == "trans_err" for r in long)
    assert again.plot(tmp_path / "plots")  # the figures draw from a read report too
    with pytest.raises(lt3d.LT3DError, match="not a report folder"):
        lt3d.read_report(tmp_path)


def test_notebook_reprs_of_empty_tables_and_gt_folders(small_tables):
    """repr() of an empty table raised TypeError (so displaying read_gt(dir) crashed where
    bike_racks was empty); a GTDir shows one line.
    """
    from lt3d.tables.gt_dir import read_gt_dir

    gt = read_gt_dir(small_tables / "gt")
    empty = gt.gt.filter(np.zeros(len(gt.gt), bool))
    text = repr(empty)
    assert "0 rows" in text and "sample_token" in text
    line = repr(gt)
    assert line.startswith("GTDir(gt: ") and "frames: 6 rows" in line and "\n" not in line and len(line) < 300


def test_info_shows_training_records_as_a_count_and_digest(world, tmp_path, run_cli):
    out = tmp_path / "cp.parquet"
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        "synth-tiny",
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
    code, text, err = run_cli("info", out, "--json")
    assert code == 0, err
    record = json.loads(text)["provenance"][-1]["training"]
    assert record["samples"].startswith("640 tokens (sha256 ") and len(text) < 6000


def test_2d_boxes_given_to_the_filter_say_where_they_go(small_tables, tmp_path, run_cli):
    """`filter --rgb` with 2D boxes said "not a nuScenes results file (no 'results' object)"."""
    import lt3d
    from lt3d.tables.io import read_parquet

    t = small_tables
    to_coco = run_cli("convert", t / "b2d.parquet", "-o", tmp_path / "b2d.json")
    assert to_coco[0] == 0, to_coco[2]
    for rgb in (t / "b2d.parquet", tmp_path / "b2d.json"):
        for command in (
            ["filter", "--radius", "2", "-o", tmp_path / "f.parquet"],
            ["sweep", "--gt", t / "gt", "--radii", "2", "-o", tmp_path / "s"],
        ):
            code, _, err = run_cli(command[0], "--lidar", t / "lidar.parquet", "--rgb", rgb, *command[1:])
            assert code == 1 and "holds 2D boxes" in err and "rescore or latefuse" in err, (rgb.name, err)
    with pytest.raises(lt3d.LT3DError, match="2D boxes go in boxes2d and feed Rescore or LateFusion"):
        lt3d.Filter()(read_parquet(t / "lidar.parquet"), lt3d.Evidence(rgb=read_parquet(t / "b2d.parquet")))


def test_sweep_on_av2_infers_its_protocol_and_says_why_a_class_gets_no_radius(av2_root, tmp_path, run_cli):
    code, _, err = run_cli("gt", "--av2-root", av2_root / "sensor", "--split", "val", "-o", tmp_path / "gt")
    assert code == 0, err
    data = pq.read_table(tmp_path / "gt" / "gt.parquet")
    rng = np.random.default_rng(0)
    pq.write_table(
        data.append_column("score", pa.array(rng.random(data.num_rows).astype(np.float32))), tmp_path / "p.parquet"
    )
    code, out, err = run_cli(
        "sweep",
        "--lidar",
        tmp_path / "p.parquet",
        "--rgb",
        tmp_path / "p.parquet",
        "--gt",
        tmp_path / "gt",
        "--radii",
        "2",
        "-o",
        tmp_path / "s",
        "--workers",
        "1",
    )
    assert code == 0, err
    assert "sweep: protocol av2-lt3d" in out and "=none" not in out
    summary = json.loads((tmp_path / "s" / "sweep.json").read_text())
    choice, num_gt = summary["best_radius_choice"], summary["num_gt"]
    assert {v for c, v in choice.items() if num_gt[c] == 0} == {"no GT"}
    assert all(v.startswith("too few GT") for c, v in choice.items() if 0 < num_gt[c] < 10)
    best = json.loads((tmp_path / "s" / "best_radii.json").read_text())
    assert all(num_gt[c] >= 10 for c in best.get("radius_per_class_m", {}))


def test_getting_started_bring_your_own_results_runs_as_written(world, av2_root, tmp_path, run_cli, monkeypatch):
    """The commands of docs/getting-started.md's "Bring your own results", verbatim, on files
    made here the way mmdetection3d, mmdetection and an AV2 detector write them.
    """
    import re
    import shlex
    from pathlib import Path

    from lt3d.data.av2_cuboids import boxes_to_av2_arrow
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.tables.gt_dir import read_gt_dir
    from lt3d.taxonomy import load_taxonomy

    text = (Path(__file__).parents[1] / "docs" / "getting-started.md").read_text()
    section = text.split("## Bring your own results", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    commands = [line for line in block.splitlines() if line.strip()]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "nuscenes").symlink_to(world)
    (tmp_path / "av2").symlink_to(av2_root)
    for i, line in enumerate(commands):
        args = shlex.split(line)
        assert args[0] == "lt3d-fuse"
        if i == 1:  # before eval: the user's files, made from the GT the first command exported
            gt = read_gt_dir(tmp_path / "gt_val")
            rng = np.random.default_rng(0)
            nusc = load_taxonomy("nuscenes")
            raw = np.asarray(gt.gt.col("category")).astype(str)
            label = np.array([nusc.category_map.get(c, "") for c in raw], dtype=object)
            keep = label != ""
            pred = gt.gt.filter(keep).with_column("label", label[keep])
            pred = pred.with_column("score", rng.uniform(0.2, 1.0, len(pred)).astype(np.float32))
            from dataclasses import replace

            from lt3d.convert.nuscenes_json import write_nuscenes_results

            write_nuscenes_results(replace(pred, taxonomy="nuscenes", extra={}), tmp_path / "results_nusc.json")
            b2d = project_gt_2d(gt.gt, gt.cameras)
            paths = dict(
                zip(zip(gt.cameras.col("sample_token"), gt.cameras.col("camera")), gt.cameras.col("image_path"))
            )
            keys = sorted(set(zip(b2d.col("sample_token"), b2d.col("camera"))))
            ids = {k: 1 + j for j, k in enumerate(keys)}
            raw2d = np.asarray(b2d.col("category")).astype(str) if b2d.has("category") else None
            lt3d_tax = load_taxonomy("nuscenes-lt3d")
            inverse = {}
            for r, c in lt3d_tax.category_map.items():
                inverse.setdefault(c, r)
            names = sorted(set(inverse.values()))
            cat_id = {n: 1 + j for j, n in enumerate(names)}
            (tmp_path / "coco_images.json").write_text(
                json.dumps(
                    {
                        "images": [
                            {
                                "id": ids[k],
                                "file_name": "samples/" + str(paths[k]).split("/samples/")[1],
                                "width": 400,
                                "height": 225,
                            }
                            for k in keys
                        ],
                        "categories": [{"id": j, "name": n} for n, j in cat_id.items()],
                    }
                )
            )
            x1, y1, x2, y2 = (b2d.col(c).astype(float) for c in ("x1", "y1", "x2", "y2"))
            labels = np.asarray(b2d.col("label")).astype(str)
            (tmp_path / "coco_results.json").write_text(
                json.dumps(
                    [
                        {
                            "image_id": ids[(t, c)],
                            "category_id": cat_id[inverse[labels[j]]],
                            "bbox": [float(x1[j]), float(y1[j]), float(x2[j] - x1[j]), float(y2[j] - y1[j])],
                            "score": float(rng.uniform(0.3, 1.0)),
                        }
                        for j, (t, c) in enumerate(zip(b2d.col("sample_token"), b2d.col("camera")))
                    ]
                )
            )
            del raw2d
        if "--av2-root" not in line and "gt_av2" in line:  # before the AV2 eval: its detections file
            av2_gt = read_gt_dir(tmp_path / "gt_av2").gt
            table = av2_gt.with_column("score", np.linspace(0.1, 1, len(av2_gt)).astype(np.float32))
            import pyarrow.feather as feather

            feather.write_feather(boxes_to_av2_arrow(table), tmp_path / "av2_detections.feather")
        code, out, err = run_cli(*args[1:])
        assert code == 0, (line, err)
    assert (tmp_path / "report" / "metrics_summary.json").is_file()
    assert json.loads((tmp_path / "report_av2" / "metrics_summary.json").read_text())["lt3d"]["roi"]["applied"]
    assert json.loads((tmp_path / "compare" / "compare.json").read_text())["methods"] == ["mmdet3d", "rescored"]
    assert json.loads((tmp_path / "report2d" / "metrics_summary.json").read_text())["num_images"] > 0


def test_av2_from_the_cli_derived_groups_and_a_labels_feather(av2_root, tmp_path, run_cli):
    """Many/Medium/Few on AV2 needed Python: `gt --derive-groups` writes a taxonomy --taxonomy
    takes, every class assigned by the split's box counts (oracle: the counts, thresholded here);
    `eval --gt` takes an AV2 labels feather.
    """
    code, out, err = run_cli(
        "gt",
        "--av2-root",
        av2_root / "sensor",
        "--split",
        "val",
        "-o",
        tmp_path / "gt",
        "--derive-groups",
        tmp_path / "groups.json",
    )
    assert code == 0, err
    spec = json.loads((tmp_path / "groups.json").read_text())
    data = pq.read_table(tmp_path / "gt" / "gt.parquet")
    labels, counts = np.unique(np.asarray(data.column("label").to_pylist()), return_counts=True)
    n = dict(zip(labels.tolist(), counts.tolist()))
    members = [c for g in spec["groups"].values() for c in g]
    assert sorted(members) == sorted(spec["classes"])  # every class in exactly one group
    for cls in spec["classes"]:
        want = "Many" if n.get(cls, 0) > 50_000 else ("Few" if n.get(cls, 0) < 5_000 else "Medium")
        assert cls in spec["groups"][want], cls
    pq.write_table(data.append_column("score", pa.array(np.ones(data.num_rows, np.float32))), tmp_path / "p.parquet")
    code, _, err = run_cli(
        "eval",
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "p.parquet",
        "-o",
        tmp_path / "r",
        "--taxonomy",
        tmp_path / "groups.json",
        "--no-plots",
        "-q",
    )
    assert code == 0, err
    summary = json.loads((tmp_path / "r" / "metrics_summary.json").read_text())
    assert summary["lt3d"]["group_definition"] == spec["groups"]
    # a labels feather as --gt: one log's annotations, that log's detections
    log = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
    tokens = np.asarray(data.column("sample_token").to_pylist()).astype(str)
    mine = np.char.startswith(tokens, log)
    one = data.filter(pa.array(mine)).append_column("score", pa.array(np.ones(int(mine.sum()), np.float32)))
    meta = {k: v for k, v in (one.schema.metadata or {}).items() if k != b"lt3d.samples"}  # this log's samples only
    pq.write_table(one.replace_schema_metadata(meta), tmp_path / "one_log.parquet")
    code, _, err = run_cli(
        "eval",
        "--gt",
        av2_root / "sensor" / "val" / log / "annotations.feather",
        "--pred",
        tmp_path / "one_log.parquet",
        "-o",
        tmp_path / "r2",
        "--no-plots",
        "-q",
    )
    assert code == 0, err
    assert json.loads((tmp_path / "r2" / "metrics_summary.json").read_text())["lt3d"]["groups"]["All"]["0"] > 0.9


def test_an_fcos3d_export_says_use_camera(world, tmp_path, run_cli):
    code, _, err = run_cli(
        "detect",
        "fcos3d",
        "--checkpoint",
        "synth-tiny",
        "--dataroot",
        world,
        "--split",
        "val",
        "-o",
        tmp_path / "fcos.parquet",
        "--workers",
        0,
    )
    assert code == 0, err
    code, _, err = run_cli("convert", tmp_path / "fcos.parquet", "-o", tmp_path / "fcos.json")
    assert code == 0, err
    meta = json.loads((tmp_path / "fcos.json").read_text())["meta"]
    assert meta["use_camera"] is True and meta["use_lidar"] is False

"""eval2d: parity with pycocotools on generated cases, input checks, the CLI and gt2d."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import error_lines
from support.coco_bridge import coco_eval, import_pycocotools

from lt3d.data.frames import cameras_table
from lt3d.errors import LT3DError
from lt3d.eval.image.evaluate import evaluate_2d
from lt3d.tables.gt_dir import GTDir, write_gt_dir
from lt3d.tables.schema import TableKind
from lt3d.tables.table import table_from_columns
from lt3d.taxonomy import load_taxonomy

TAX = load_taxonomy("nuscenes-lt3d")
CAMS = ("CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT")
W, H = 400, 225


def make_cameras(n_samples, cams=CAMS):
    tokens = [f"s{i:03d}" for i in range(n_samples) for _ in cams]
    names = [c for _ in range(n_samples) for c in cams]
    k = np.array([[250.0, 0, 200], [0, 250.0, 112], [0, 0, 1]])
    return cameras_table(
        tokens,
        names,
        np.tile([W, H], (len(tokens), 1)),
        np.tile(k, (len(tokens), 1, 1)),
        np.tile(np.eye(4), (len(tokens), 1, 1)),
        None,
        {"tool": "test"},
    )


def boxes2d(rows, scored):
    cols = {
        "sample_token": np.array([r[0] for r in rows], dtype=object),
        "camera": np.array([r[1] for r in rows], dtype=object),
        "label": np.array([r[2] for r in rows], dtype=object),
        **{c: np.array([r[3 + i] for r in rows], dtype=np.float64) for i, c in enumerate(("x1", "y1", "x2", "y2"))},
    }
    if scored:
        cols["score"] = np.array([r[7] for r in rows], dtype=np.float32)
    return table_from_columns(cols, TableKind.BOXES2D, taxonomy=TAX.name)


def random_case(seed, n_samples=6, classes=TAX.classes[:8], integer=False, crowd=False, ties=False):
    rng = np.random.default_rng(seed)
    gt_rows, pred_rows = [], []
    for s in range(n_samples):
        for cam in CAMS:
            n_gt = 0 if rng.random() < 0.15 else int(rng.integers(1, 12))  # empty images too
            for _ in range(n_gt):
                lab = str(rng.choice(classes))
                if integer:
                    x1, y1 = (int(v) for v in rng.integers(0, 30, 2))
                    w, h = (int(v) for v in rng.integers(1, 6, 2))
                else:
                    x1, y1 = rng.uniform(0, W - 60), rng.uniform(0, H - 60)
                    w, h = rng.uniform(3, 60, 2)
                gt_rows.append((f"s{s:03d}", cam, lab, x1, y1, x1 + w, y1 + h))
                for _ in range(int(rng.integers(0, 3))):  # detections near the GT, some with the wrong class
                    jit = rng.integers(-1, 2, 4) if integer else rng.normal(0, 0.12 * min(w, h), 4)
                    bx = np.clip(np.array([x1, y1, x1 + w, y1 + h], dtype=np.float64) + jit, 0, [W, H, W, H])
                    if bx[2] <= bx[0] or bx[3] <= bx[1]:
                        continue
                    plab = lab if rng.random() < 0.8 else str(rng.choice(TAX.classes))
                    pred_rows.append((f"s{s:03d}", cam, plab, *bx, rng.random()))
            n_fp = int(rng.integers(0, 6)) + (130 if crowd and rng.random() < 0.3 else 0)
            crowd_label = str(rng.choice(classes))
            for j in range(n_fp):  # clutter; in crowded images more than 100 of one class
                x1, y1 = rng.uniform(0, W - 40), rng.uniform(0, H - 40)
                w, h = rng.uniform(2, 40, 2)
                lab = crowd_label if j >= 5 else str(rng.choice(TAX.classes))
                pred_rows.append((f"s{s:03d}", cam, lab, x1, y1, x1 + w, y1 + h, rng.random()))
    if ties:
        pred_rows = [(*r[:7], round(r[7], 1)) for r in pred_rows]
    return make_cameras(n_samples), boxes2d(gt_rows, False), boxes2d(pred_rows, True)


@pytest.mark.parametrize(
    "case",
    [
        dict(seed=0),
        dict(seed=1, ties=True),
        dict(seed=2, integer=True, ties=True),
        dict(seed=3, crowd=True),
        dict(seed=4, crowd=True, ties=True, integer=True),
        dict(seed=5, classes=TAX.classes),
    ],
)
def test_eval2d_equals_pycocotools(case):
    import_pycocotools()
    cameras, gt2d, pred = random_case(**case)
    report = evaluate_2d(GTDir(gt=None, frames=None, cameras=cameras, gt2d=gt2d), pred, TAX)
    stats0, stats1, ap, ap50 = coco_eval(gt2d, pred, cameras, TAX.classes)
    s = report.summary
    assert set(s["ap"]) == set(ap)
    assert s["mean_ap"] == pytest.approx(stats0, abs=1e-9)
    assert s["mean_ap50"] == pytest.approx(stats1, abs=1e-9)
    for c in ap:
        assert s["ap"][c] == pytest.approx(ap[c], abs=1e-9), c
        assert s["ap50"][c] == pytest.approx(ap50[c], abs=1e-9), c
    assert 0.05 < stats1 < 0.99  # a case that exercises both matches and misses


def test_eval2d_per_camera_equals_pycocotools_on_that_camera():
    import_pycocotools()
    cameras, gt2d, pred = random_case(7, ties=True)
    report = evaluate_2d(GTDir(gt=None, frames=None, cameras=cameras, gt2d=gt2d), pred, TAX)
    for cam in CAMS:

        def only(t, cam=cam):
            return t.filter(np.asarray(t.data.column("camera").to_pylist()) == cam)

        stats0, stats1, _, _ = coco_eval(only(gt2d), only(pred), only(cameras), TAX.classes)
        assert report.summary["per_camera"][cam]["mean_ap"] == pytest.approx(stats0, abs=1e-9)
        assert report.summary["per_camera"][cam]["mean_ap50"] == pytest.approx(stats1, abs=1e-9)


def test_eval2d_hand_case():
    """Two GT cars, three detections: a hit at IoU 1, a duplicate, a miss -> AP50 by hand."""
    cameras = make_cameras(1)
    gt2d = boxes2d([("s000", "CAM_FRONT", "car", 0, 0, 10, 10), ("s000", "CAM_FRONT", "car", 50, 50, 60, 60)], False)
    pred = boxes2d(
        [
            ("s000", "CAM_FRONT", "car", 0, 0, 10, 10, 0.9),
            ("s000", "CAM_FRONT", "car", 0, 0, 10, 10, 0.8),
            ("s000", "CAM_FRONT", "car", 52, 50, 62, 60, 0.7),
        ],
        True,
    )
    report = evaluate_2d(GTDir(gt=None, frames=None, cameras=cameras, gt2d=gt2d), pred, TAX)
    # IoU of the third box with the second GT: 8x10 / (100 + 100 - 80) = 2/3 >= 0.5: TP at 0.5.
    # Ranked: TP, FP, TP -> precision 1, 1/2, 2/3; recall 1/2, 1/2, 1. Envelope: 1 up to recall .5, 2/3 after.
    expected = (51 * 1.0 + 50 * (2 / 3)) / 101
    assert report.summary["ap50"]["car"] == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda rows: rows + [("s000", "CAM_SIDE", "car", 0, 0, 5, 5, 0.5)], "not cameras of the GT"),
        (lambda rows: rows + [("s999", "CAM_FRONT", "car", 0, 0, 5, 5, 0.5)], "not in the GT's cameras.parquet"),
        (lambda rows: rows + [("s000", "CAM_FRONT", "car", 10, 0, 5, 5, 0.5)], "x2 < x1"),
        (lambda rows: rows + [("s000", "CAM_FRONT", "car", 390, 0, 420, 5, 0.5)], "outside their image"),
        (lambda rows: rows + [("s000", "CAM_FRONT", "car", np.nan, 0, 5, 5, 0.5)], "NaN"),
    ],
)
def test_eval2d_bad_predictions(mutate, message):
    cameras = make_cameras(1)
    gt2d = boxes2d([("s000", "CAM_FRONT", "car", 0, 0, 10, 10)], False)
    pred = boxes2d(mutate([("s000", "CAM_FRONT", "car", 0, 0, 10, 10, 0.9)]), True)
    with pytest.raises(LT3DError, match=message):
        evaluate_2d(GTDir(gt=None, frames=None, cameras=cameras, gt2d=gt2d), pred, TAX)


def test_eval2d_refuses_predictions_that_miss_gt_samples(tmp_path: Path, run_cli):
    """Predictions for 3 of 6 GT samples: refused in one line (the recall would silently halve);
    ``allow_missing_samples`` scores the missing ones as empty images, as pycocotools does with
    the same tables; samples a table declares (a detector that found nothing there) count as
    covered.
    """
    from dataclasses import replace

    import_pycocotools()
    cameras, gt2d, pred = random_case(0)
    kept = np.isin(np.asarray(pred.data.column("sample_token").to_pylist()), ["s000", "s001", "s002"])
    half = pred.filter(kept)
    gt_dir = GTDir(gt=None, frames=None, cameras=cameras, gt2d=gt2d)
    with pytest.raises(LT3DError, match=r"3 of the GT.s 6 sample\(s\) are missing .*s003.*allow_missing_samples=True"):
        evaluate_2d(gt_dir, half, TAX)
    report = evaluate_2d(gt_dir, half, TAX, allow_missing_samples=True)
    stats0, stats1, _, _ = coco_eval(gt2d, half, cameras, TAX.classes)
    assert report.summary["missing_samples"] == 3
    assert report.summary["mean_ap"] == pytest.approx(stats0, abs=1e-9)
    assert report.summary["mean_ap50"] == pytest.approx(stats1, abs=1e-9)
    declared = replace(half, samples=tuple(f"s{i:03d}" for i in range(6)))
    assert evaluate_2d(gt_dir, declared, TAX).summary["missing_samples"] == 0
    from lt3d.tables.io import write_parquet

    write_gt_dir(tmp_path / "gt", GTDir(gt=boxes3d_stub(), frames=None, cameras=cameras, gt2d=gt2d))
    write_parquet(half, tmp_path / "half.parquet")
    code, _, err = run_cli("eval2d", "--gt", tmp_path / "gt", "--pred", tmp_path / "half.parquet", "-o", tmp_path / "o")
    assert code == 1 and len(error_lines(err)) == 1 and "--allow-missing-samples" in err
    assert not (tmp_path / "o").exists()
    code, _, err = run_cli(
        "eval2d",
        "--gt",
        tmp_path / "gt",
        "--pred",
        tmp_path / "half.parquet",
        "-o",
        tmp_path / "o",
        "--allow-missing-samples",
        "--no-plots",
        "-q",
    )
    assert code == 0, err
    assert json.loads((tmp_path / "o" / "metrics_summary.json").read_text())["missing_samples"] == 3


def test_eval2d_cli(tmp_path: Path, run_cli):
    cameras, gt2d, pred = random_case(11)
    gt_dir = tmp_path / "gt"
    write_gt_dir(gt_dir, GTDir(gt=boxes3d_stub(), frames=None, cameras=cameras, gt2d=gt2d))
    from lt3d.tables.io import write_parquet

    write_parquet(pred, tmp_path / "pred.parquet")
    code, out, err = run_cli("eval2d", "--gt", gt_dir, "--pred", tmp_path / "pred.parquet", "-o", tmp_path / "out")
    assert code == 0, err
    summary = json.loads((tmp_path / "out" / "metrics_summary.json").read_text())
    assert set(summary) >= {"ap", "ap50", "mean_ap", "mean_ap50", "groups", "per_camera"}
    assert (tmp_path / "out" / "pr_All.png").is_file()
    code, out, err = run_cli("eval2d", "--gt", gt_dir, "--pred", tmp_path / "missing.parquet", "-o", tmp_path / "o2")
    assert code == 1 and "no such file" in err and len(error_lines(err)) == 1
    assert not (tmp_path / "o2").exists()


def boxes3d_stub():
    cols = {
        "sample_token": np.array(["s000"], dtype=object),
        "label": np.array(["car"], dtype=object),
        **{c: np.array([1.0]) for c in ("x", "y", "z", "length", "width", "height")},
        "yaw": np.zeros(1),
        "vx": np.zeros(1),
        "vy": np.zeros(1),
    }
    from lt3d.tables.schema import Frame

    return table_from_columns(cols, TableKind.BOXES3D, frame=Frame.EGO, taxonomy=TAX.name)


def test_eval2d_cli_takes_a_2d_only_gt_folder(tmp_path: Path, run_cli):
    """A GT folder of cameras.parquet and gt2d.parquet alone, as eval2d's help says."""
    cameras, gt2d, pred = random_case(12)
    write_gt_dir(tmp_path / "gt2d_only", GTDir(gt=None, frames=None, cameras=cameras, gt2d=gt2d))
    assert sorted(p.name for p in (tmp_path / "gt2d_only").iterdir()) == ["cameras.parquet", "gt2d.parquet"]
    from lt3d.tables.io import write_parquet

    write_parquet(pred, tmp_path / "pred.parquet")
    code, _, err = run_cli(
        "eval2d",
        "--gt",
        tmp_path / "gt2d_only",
        "--pred",
        tmp_path / "pred.parquet",
        "-o",
        tmp_path / "out",
        "--no-plots",
    )
    assert code == 0, err
    summary = json.loads((tmp_path / "out" / "metrics_summary.json").read_text())
    direct = evaluate_2d(GTDir(gt=None, frames=None, cameras=cameras, gt2d=gt2d), pred, TAX).summary
    assert summary["mean_ap"] == pytest.approx(direct["mean_ap"], abs=1e-12)
    (tmp_path / "half").mkdir()
    write_gt_dir(tmp_path / "half", GTDir(gt=None, frames=None, cameras=cameras))
    code, _, err = run_cli(
        "eval2d", "--gt", tmp_path / "half", "--pred", tmp_path / "pred.parquet", "-o", tmp_path / "o2"
    )
    assert code == 1 and "gt2d.parquet" in err and len(error_lines(err)) == 1 and not (tmp_path / "o2").exists()


def _coco_files(tmp_path: Path, seed: int, raw_names: bool):
    """A plain COCO dataset JSON (no sample tokens or cameras) and a results list of the same case."""
    cameras, gt2d, pred = random_case(seed, ties=True)
    keys = sorted(set(zip(cameras.data.column("sample_token").to_pylist(), cameras.data.column("camera").to_pylist())))
    image_id = {k: 100 + i for i, k in enumerate(keys)}
    raw = {v: k for k, v in TAX.category_map.items()} if raw_names else {}
    cat_id = {c: 7 + k for k, c in enumerate(TAX.classes)}
    categories = [{"id": i, "name": raw.get(c, c)} for c, i in cat_id.items()]

    def rows(table):
        xyxy = np.stack([table.col(c).astype(np.float64) for c in ("x1", "y1", "x2", "y2")], axis=1)
        keys_ = zip(table.data.column("sample_token").to_pylist(), table.data.column("camera").to_pylist())
        return [
            (image_id[k], cat_id[lab], [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])])
            for k, lab, b in zip(keys_, table.data.column("label").to_pylist(), xyxy)
        ]

    anns = [
        {"id": i + 1, "image_id": im, "category_id": c, "bbox": b, "area": b[2] * b[3], "iscrowd": 0}
        for i, (im, c, b) in enumerate(rows(gt2d))
    ]
    images = [{"id": i, "file_name": f"img{i}.jpg", "width": W, "height": H} for i in image_id.values()]
    (tmp_path / "gt.json").write_text(json.dumps({"images": images, "annotations": anns, "categories": categories}))
    scores = pred.col("score").astype(np.float64)
    results = [
        {"image_id": im, "category_id": c, "bbox": b, "score": float(s)} for (im, c, b), s in zip(rows(pred), scores)
    ]
    (tmp_path / "results.json").write_text(json.dumps(results))
    return categories


@pytest.mark.parametrize("seed, raw_names", [(21, False), (22, True)])
def test_eval2d_on_coco_json_files_equals_pycocotools_on_them(tmp_path: Path, run_cli, seed, raw_names):
    """What a pycocotools user has: a COCO dataset JSON as --gt and a results list as --pred (tied
    scores included; raw nuScenes category names mapped through the taxonomy). The oracle is
    pycocotools' COCOeval on the very same two files.
    """
    import_pycocotools()
    import contextlib
    import io

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    categories = _coco_files(tmp_path, seed, raw_names)
    code, _, err = run_cli(
        "eval2d",
        "--gt",
        tmp_path / "gt.json",
        "--pred",
        tmp_path / "results.json",
        "-o",
        tmp_path / "out",
        "--no-plots",
    )
    assert code == 0, err
    ours = json.loads((tmp_path / "out" / "metrics_summary.json").read_text())
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(tmp_path / "gt.json"))
        ev = COCOeval(gt, gt.loadRes(str(tmp_path / "results.json")), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    assert ours["mean_ap"] == pytest.approx(ev.stats[0], abs=1e-6)
    assert ours["mean_ap50"] == pytest.approx(ev.stats[1], abs=1e-6)
    precision = ev.eval["precision"][:, :, :, 0, 2]
    checked = 0
    for k, cat in enumerate(sorted(categories, key=lambda c: c["id"])):
        if (precision[:, :, k] > -1).any():
            label = TAX.category_map.get(cat["name"], cat["name"]) if raw_names else cat["name"]
            assert ours["ap"][label] == pytest.approx(float(np.mean(precision[:, :, k])), abs=1e-6), label
            checked += 1
    assert checked >= 5


def test_coco_ground_truth_refusals(tmp_path: Path, run_cli):
    _coco_files(tmp_path, 23, False)
    doc = json.loads((tmp_path / "gt.json").read_text())
    doc["annotations"][0]["iscrowd"] = 1
    (tmp_path / "crowd.json").write_text(json.dumps(doc))
    code, _, err = run_cli(
        "eval2d", "--gt", tmp_path / "crowd.json", "--pred", tmp_path / "results.json", "-o", tmp_path / "o"
    )
    assert code == 1 and "crowd" in err and len(error_lines(err)) == 1 and not (tmp_path / "o").exists()
    doc = json.loads((tmp_path / "gt.json").read_text())
    for c in doc["categories"]:
        c["name"] = "person"
    (tmp_path / "person.json").write_text(json.dumps(doc))
    code, _, err = run_cli(
        "eval2d", "--gt", tmp_path / "person.json", "--pred", tmp_path / "results.json", "-o", tmp_path / "o"
    )
    assert code == 1 and "none of the categories" in err and not (tmp_path / "o").exists()
    code, _, err = run_cli(
        "eval2d",
        "--gt",
        tmp_path / "gt.json",
        "--pred",
        tmp_path / "results.json",
        "-o",
        tmp_path / "o",
        "--image-map",
        tmp_path / "gt.json",
    )
    assert code == 1 and "--image-map" in err

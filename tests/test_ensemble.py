"""The ensemble stage: weighted boxes fusion equal to ensemble-boxes on axis-aligned boxes, a
brute force with shapely on rotated ones, scores in [0, 1], NMS baselines, provenance.
"""

import numpy as np
import pytest

import lt3d
from lt3d.errors import LT3DError
from lt3d.fusion.ensemble import Ensemble
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import table_from_columns
from lt3d.taxonomy import load_taxonomy

CLASSES = load_taxonomy("nuscenes-lt3d").classes[:3]


def table(x, y, length, width, yaw, score, label, sample="s0", tool="m"):
    n = len(x)
    cols = {
        "sample_token": np.array([sample] * n, dtype=object),
        "label": np.array([CLASSES[i] for i in label], dtype=object),
        "score": np.asarray(score, float),
        "x": np.asarray(x, float),
        "y": np.asarray(y, float),
        "z": np.zeros(n),
        "length": np.asarray(length, float),
        "width": np.asarray(width, float),
        "height": np.ones(n),
        "yaw": np.asarray(yaw, float),
        "vx": np.zeros(n),
        "vy": np.zeros(n),
    }
    return table_from_columns(
        cols,
        TableKind.BOXES3D,
        frame=Frame.EGO,
        taxonomy="nuscenes-lt3d",
        provenance=({"tool": tool},),
        samples=(sample,),
    )


def _models(seed: int, n_models: int = 3, n_objects: int = 12):
    """Normalised axis-aligned boxes as ensemble-boxes wants them: objects seen by several models
    with jitter, plus clutter; distinct scores (no ties).
    """
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.15, 0.85, (n_objects, 2))
    sizes = rng.uniform(0.04, 0.15, (n_objects, 2))
    labels = rng.integers(0, len(CLASSES), n_objects)
    out = []
    for _ in range(n_models):
        seen = rng.random(n_objects) < 0.8
        c = centres[seen] + rng.normal(0, 0.01, (seen.sum(), 2))
        s = sizes[seen] * rng.uniform(0.85, 1.15, (seen.sum(), 2))
        lab = labels[seen].copy()
        k = int(rng.integers(1, 4))
        c = np.vstack([c, rng.uniform(0.1, 0.9, (k, 2))])
        s = np.vstack([s, rng.uniform(0.03, 0.1, (k, 2))])
        lab = np.r_[lab, rng.integers(0, len(CLASSES), k)]
        boxes = np.clip(np.c_[c - s / 2, c + s / 2], 0, 1)
        out.append((boxes, rng.uniform(0.05, 1.0, len(boxes)), lab))
    return out


@pytest.mark.parametrize("conf_type", ["avg", "max", "box_and_model_avg", "absent_model_aware_avg"])
@pytest.mark.parametrize("seed, weights", [(0, [1, 1, 1]), (1, [2, 1, 1]), (2, [1, 3, 2])])
def test_wbf_equals_ensemble_boxes_on_axis_aligned_boxes(conf_type, seed, weights):
    import ensemble_boxes as eb  # a dev dependency: always there in CI

    models = _models(seed)
    want_boxes, want_scores, want_labels = eb.weighted_boxes_fusion(
        [m[0].tolist() for m in models],
        [m[1].tolist() for m in models],
        [m[2].tolist() for m in models],
        weights=weights,
        iou_thr=0.55,
        skip_box_thr=0.0,
        conf_type=conf_type,
    )
    tables = [
        table(
            (b[:, 0] + b[:, 2]) / 2,
            (b[:, 1] + b[:, 3]) / 2,
            b[:, 2] - b[:, 0],
            b[:, 3] - b[:, 1],
            np.zeros(len(b)),
            s,
            lab,
        )
        for b, s, lab in models
    ]
    fused = (
        Ensemble(weights=tuple(weights), iou_threshold=0.55, score=conf_type.replace("_", "-")).ensemble(tables).table
    )
    got_scores = fused.col("score").astype(float)
    want = np.clip(want_scores, None, 1.0)  # ours clips WBF's avg where it exceeds 1
    order_want, order_got = np.argsort(-want, kind="stable"), np.argsort(-got_scores, kind="stable")
    assert len(got_scores) == len(want_scores)
    np.testing.assert_allclose(got_scores[order_got], want[order_want], atol=1e-5)
    x, y, length, w = (fused.col(c).astype(float)[order_got] for c in ("x", "y", "length", "width"))
    np.testing.assert_allclose(
        np.c_[x - length / 2, y - w / 2, x + length / 2, y + w / 2], want_boxes[order_want], atol=1e-5
    )
    labels = [CLASSES.index(c) for c in fused.col("label")[order_got]]
    assert labels == want_labels[order_want].astype(int).tolist()
    assert (got_scores >= 0).all() and (got_scores <= 1).all()


def _shapely_iou(a, b):
    from shapely.geometry import Polygon

    def poly(x, y, length, width, yaw):
        c, s = np.cos(yaw), np.sin(yaw)
        pts = [
            (x + c * dx - s * dy, y + s * dx + c * dy)
            for dx, dy in (
                (length / 2, width / 2),
                (-length / 2, width / 2),
                (-length / 2, -width / 2),
                (length / 2, -width / 2),
            )
        ]
        return Polygon(pts)

    pa, pb = poly(*a), poly(*b)
    inter = pa.intersection(pb).area
    return inter / (pa.area + pb.area - inter)


def _brute_force_wbf(boxes, scores, labels, models, weights, thr):
    """WBF's clustering written plainly with shapely's rotated IoU; returns clusters (member
    index lists) in creation order per label.
    """
    ws = scores * np.asarray(weights)[models]
    clusters = []
    for label in sorted(set(labels)):
        idx = [i for i in np.argsort(-ws, kind="stable") if labels[i] == label]
        mine, fused = [], []
        for j in idx:
            ious = [_shapely_iou(boxes[j], f) for f in fused]
            if ious and max(ious) > thr:
                k = int(np.argmax(ious))
                mine[k].append(j)
                w = ws[mine[k]]
                ref = boxes[mine[k][0]][4]
                d = (boxes[mine[k], 4] - ref + np.pi) % (2 * np.pi) - np.pi
                d = np.where(d > np.pi / 2, d - np.pi, np.where(d < -np.pi / 2, d + np.pi, d))
                yaw = ref + np.arctan2(np.sum(w * np.sin(d)), np.sum(w * np.cos(d)))
                fused[k] = (*(np.sum(w[:, None] * boxes[mine[k], :4], axis=0) / w.sum()), yaw)
            else:
                mine.append([j])
                fused.append(tuple(boxes[j]))
        clusters += [(label, m, f) for m, f in zip(mine, fused)]
    return clusters


def test_rotated_wbf_equals_a_brute_force_with_shapely():
    rng = np.random.default_rng(7)
    n_obj = 10
    centres = rng.uniform(-20, 20, (n_obj, 2))
    dims = rng.uniform(1, 5, (n_obj, 2))
    yaws = rng.uniform(-np.pi, np.pi, n_obj)
    labs = rng.integers(0, 2, n_obj)
    tabs, all_rows = [], []
    for m in range(3):
        c = centres + rng.normal(0, 0.2, centres.shape)
        # one model reports some boxes turned by 180 degrees: the same footprint
        yaw = yaws + rng.normal(0, 0.05, n_obj) + np.where(rng.random(n_obj) < 0.3, np.pi, 0.0)
        d = dims * rng.uniform(0.9, 1.1, dims.shape)
        s = rng.uniform(0.1, 1.0, n_obj)
        tabs.append(table(c[:, 0], c[:, 1], d[:, 0], d[:, 1], yaw, s, labs))
        all_rows += [(c[i, 0], c[i, 1], d[i, 0], d[i, 1], yaw[i], s[i], labs[i], m) for i in range(n_obj)]
    arr = np.array(all_rows)
    weights = (1.0, 2.0, 1.0)
    fused = Ensemble(weights=weights, iou_threshold=0.3).ensemble(tabs).table
    clusters = _brute_force_wbf(arr[:, :5], arr[:, 5], arr[:, 6].astype(int), arr[:, 7].astype(int), weights, 0.3)
    assert len(fused) == len(clusters)
    got = sorted(
        zip(
            fused.col("x").astype(float),
            fused.col("y").astype(float),
            fused.col("yaw").astype(float),
            fused.col("ensemble_members"),
        )
    )
    want = sorted((f[0], f[1], f[4], len(m)) for _, m, f in clusters)
    for g, w in zip(got, want):
        assert g[0] == pytest.approx(w[0], abs=1e-6) and g[1] == pytest.approx(w[1], abs=1e-6)
        assert np.cos(g[2] - w[2]) == pytest.approx(1.0, abs=1e-9) and g[3] == w[3]
    # the turned boxes did not pull the fused headings sideways: each is near one member's, mod pi
    assert max(fused.col("ensemble_members")) >= 3


def test_scores_stay_in_unit_range_and_clipping_is_counted():
    """Unequal weights and two boxes of one table in a cluster: WBF's avg would exceed 1."""
    a = table([0, 0.1], [0, 0], [4, 4], [2, 2], [0, 0], [1.0, 0.99], [0, 0])
    b = table([5], [5], [1], [1], [0], [0.5], [0])
    result = Ensemble(weights=(3.0, 1.0), score="avg").ensemble([a, b])
    scores = result.table.col("score").astype(float)
    assert (scores <= 1).all() and (scores >= 0).all()
    assert result.summaries[0].totals()["score_clipped_to_1"] == 1


def test_nms_and_soft_nms_baselines():
    a = table([0, 0.2, 10], [0, 0, 0], [4, 4, 2], [2, 2, 1], [0, 0, 0], [0.9, 0.8, 0.5], [0, 0, 0])
    b = table([0.1], [0], [4], [2], [0.05], [0.95], [0])
    nms = Ensemble(method="nms", iou_threshold=0.5).ensemble([a, b]).table
    assert len(nms) == 2 and sorted(nms.col("score").astype(float)) == pytest.approx([0.25, 0.475])
    soft = Ensemble(method="soft-nms").ensemble([a, b]).table
    s = np.sort(soft.col("score").astype(float))
    assert len(soft) == 4 and s[-1] == pytest.approx(0.475)
    assert (s[:-1] < np.array([0.25, 0.4, 0.45])).sum() >= 1  # overlapping boxes decayed


def test_the_stage_composes_and_keeps_every_inputs_provenance():
    ex = lt3d.example_tables(n_samples=4, seed=1)
    other = ex.lidar.with_column("x", ex.lidar.col("x") + 0.1).with_provenance({"tool": "seed1"})
    result = Ensemble()(ex.lidar, lt3d.Evidence(others=(other,)))
    assert result.table.provenance[-1]["stage"] == "ensemble"
    pipe = Ensemble() | lt3d.Rescore()
    out = pipe(ex.lidar, lt3d.Evidence(others=(other,), boxes2d=ex.boxes2d, cameras=ex.cameras)).table
    assert [p.get("stage") for p in out.provenance[-2:]] == ["ensemble", "rescore"]
    with pytest.raises(LT3DError, match="needs `others` evidence"):
        Ensemble()(ex.lidar, lt3d.Evidence())
    with pytest.raises(LT3DError, match="method"):
        Ensemble(method="vote")


def test_ensemble_cli(tmp_path, run_cli):
    from lt3d.tables.io import read_parquet, write_parquet

    a = table([0, 10], [0, 0], [4, 2], [2, 1], [0, 0], [0.9, 0.6], [0, 1])
    b = table([0.2, 30], [0, 0], [4, 2], [2, 1], [0.1, 0], [0.8, 0.7], [0, 1])
    write_parquet(a, tmp_path / "a.parquet")
    write_parquet(b, tmp_path / "b.parquet")
    code, out, err = run_cli(
        "ensemble",
        tmp_path / "a.parquet",
        tmp_path / "b.parquet",
        "--weights",
        "2,1",
        "-o",
        tmp_path / "e.parquet",
        "-q",
    )
    assert code == 0, err
    fused = read_parquet(tmp_path / "e.parquet")
    assert len(fused) == 3 and sorted(fused.col("ensemble_members").tolist()) == [1, 1, 2]
    code, _, err = run_cli(
        "ensemble", tmp_path / "a.parquet", tmp_path / "b.parquet", "--weights", "2", "-o", tmp_path / "x.parquet"
    )
    assert code == 1 and "--weights" in err and not (tmp_path / "x.parquet").exists()
    code, _, err = run_cli("ensemble", tmp_path / "a.parquet", tmp_path / "b.parquet", "-o", tmp_path / "e.parquet")
    assert code == 1 and "--overwrite" in err


def test_fused_tables_keep_the_nuscenes_limit_per_sample():
    """Boxes no other table confirms stay, so two tables of 400 disjoint boxes fuse to 800: the
    default cap keeps each sample's 500 highest scores (oracle: a sort by hand).
    """
    from test_fusion import boxes3d

    rng = np.random.default_rng(0)
    a = boxes3d(
        [("s0", "car", 10.0 * i, 0, 0, float(rng.uniform(0.1, 1))) for i in range(400)] + [("s1", "car", 0, 0, 0, 0.5)]
    )
    b = boxes3d([("s0", "car", 10.0 * i, 50, 0, float(rng.uniform(0.1, 1))) for i in range(400)])
    result = Ensemble().ensemble([a, b])
    out = result.table
    s0 = out.filter(out.col("sample_token") == "s0")
    assert len(s0) == 500 and len(out) == 501
    every = np.sort(np.r_[a.col("score")[:400], b.col("score")])[::-1]
    np.testing.assert_allclose(np.sort(s0.col("score"))[::-1], every[:500] / 2)  # avg of one box of two tables
    assert result.summaries[0].totals()["capped"] == 300
    assert len(Ensemble(max_per_sample=None).ensemble([a, b]).table) == 801
    with pytest.raises(LT3DError, match="max_per_sample must be a whole number"):
        Ensemble(max_per_sample=0)

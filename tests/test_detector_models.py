"""Detector models: hierarchical targets, shapes and a finite loss on the real nuScenes sweep."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import torch

from lt3d.detectors.base import ClassStats
from lt3d.detectors.centerpoint import CenterPoint, centerpoint_presets
from lt3d.detectors.data.dataset import collate, crop_points
from lt3d.detectors.data.sources import InfosLidarSource
from lt3d.detectors.pointpillars import PointPillars, pointpillars_presets
from lt3d.taxonomy import load_taxonomy

TAX = load_taxonomy("nuscenes-lt3d")
CHILD = TAX.index("child")
ADULT = TAX.index("adult")
CAR = TAX.index("car")
STATS = ClassStats(
    np.array([[4.6, 1.9, 1.7] if c in TAX.members("vehicle") else [0.7, 0.6, 1.6] for c in TAX.classes]),
    np.full(18, -1.0),
    np.ones(18),
)


def child_box(x=3.0, y=2.0):
    return np.array([[x, y, -1.0, 0.5, 0.48, 1.2, 0.3, 0.5, 0.0]], np.float32), np.array([CHILD])


def test_centerpoint_child_lights_child_pedestrian_and_object():
    model = CenterPoint(centerpoint_presets()["tiny"], TAX)
    names = model.space.names
    assert len(names) == 22 and names[-1] == "object" and names[18:21] == ("vehicle", "pedestrian", "movable")
    boxes, labels = child_box()
    t = model.targets(boxes, labels)
    ix, iy = model.coder.cells(boxes)[0]
    lit = {names[k] for k in range(22) if t["heatmap"][k, iy, ix] == 1.0}
    assert lit == {"child", "pedestrian", "object"}
    assert t["heatmap"][ADULT].max() == 0.0
    assert (
        t["ind"][0] == iy * model.size_hw[1] + ix and t["code_weight"][0, 0] == 1.0 and t["code_weight"][1].sum() == 0
    )
    flat = CenterPoint(replace(centerpoint_presets()["tiny"], hierarchy=False), TAX)
    t_flat = flat.targets(boxes, labels)
    assert t_flat["heatmap"].shape[0] == 18
    assert [k for k in range(18) if t_flat["heatmap"][k].max() == 1.0] == [CHILD]


def test_pointpillars_child_lights_coarse_and_object_columns():
    model = PointPillars(pointpillars_presets()["tiny"], TAX, STATS)
    boxes, labels = child_box()
    t = model.targets(boxes, labels)
    cls = model.targets.anchor_class
    label = t["anchor_label"]
    assert label.shape == (len(cls), 3)
    assert set(cls[label[:, 0] == 1]) == {CHILD}  # fine column: the child's own anchors only
    assert len(t["pos_index"]) == (label[:, 0] == 1).sum() >= 1
    pedestrian_classes = {TAX.index(c) for c in TAX.members("pedestrian")}
    assert set(cls[label[:, 1] == 1]) <= pedestrian_classes and ADULT in set(cls[label[:, 1] == 1])
    assert set(cls[label[:, 2] == 1]) >= set(cls[label[:, 1] == 1])  # object: any anchor that fits
    assert CAR not in set(cls[label[:, 1] == 1])


def _real_batch(nusc_infos):
    """The real keyframe's points and its GT (the infos' 10 classes mapped onto LT3D names)."""
    source = InfosLidarSource(nusc_infos)
    frame = source.load(0)
    info = json.loads(nusc_infos.read_text())["data_list"][0]
    names = [
        "car",
        "truck",
        "trailer",
        "bus",
        "construction_vehicle",
        "bicycle",
        "motorcycle",
        "adult",
        "traffic_cone",
        "barrier",
    ]
    inst = [i for i in info["instances"] if i["bbox_label_3d"] >= 0]
    boxes = np.array([i["bbox_3d"] + i["velocity"] for i in inst], np.float32)
    labels = np.array([TAX.index(names[i["bbox_label_3d"]]) for i in inst])
    return frame, boxes, labels


def test_models_on_the_real_nuscenes_sweep(nusc_infos):
    frame, boxes, labels = _real_batch(nusc_infos)
    assert frame.points.shape == (34688, 5) and (frame.points[:, 4] == 0).all()
    for model in (
        CenterPoint(centerpoint_presets()["tiny"], TAX),
        PointPillars(pointpillars_presets()["tiny"], TAX, STATS),
    ):
        item = {"points": torch.from_numpy(crop_points(frame.points, model.grid))}
        item.update({k: torch.from_numpy(v) for k, v in model.targets(boxes, labels).items()})
        batch = collate([item, item])
        out = model(batch["points"], batch["batch_index"], 2)
        losses = model.loss(out, batch)
        assert all(torch.isfinite(v) for v in losses.values()) and losses["loss"] > 0
        losses["loss"].backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)
        model.eval()
        dets = model.detect(model(batch["points"], batch["batch_index"], 2))
        assert len(dets) == 2
        for d in dets:
            assert d.boxes.shape[1] == 9 and len(d.boxes) == len(d.scores) == len(d.labels) <= 500
            assert ((d.labels >= 0) & (d.labels < 18)).all()


def _micro_centerpoint(**changes) -> CenterPoint:
    from lt3d.detectors.models.backbone import BackboneConfig
    from lt3d.detectors.ops.pillars import PillarGrid

    cfg = replace(
        centerpoint_presets()["tiny"],
        grid=PillarGrid(range_m=(-12.8, -12.8, -5.0, 12.8, 12.8, 3.0), pillar_m=0.8),
        backbone=BackboneConfig(
            pillar_channels=8, channels=(8, 8, 8), layers=(0, 0, 0), neck_channels=8, lag_scale=10.0
        ),
        head_channels=8,
        **changes,
    )
    torch.manual_seed(0)
    return CenterPoint(cfg, load_taxonomy("nuscenes-lt3d")).eval()


def _random_cloud(seed: int, n: int = 3000) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    pts = np.column_stack(
        [rng.uniform(-12, 12, (n, 2)), rng.uniform(-2, 1, n), rng.uniform(0, 255, n), rng.choice([0.0, 0.05, 0.1], n)]
    )
    return torch.from_numpy(pts.astype(np.float32))


def test_centerpoint_double_flip_averages_the_mirrored_views_flipped_back():
    """Oracle: the plain model run on each mirrored cloud, its maps mirrored back in numpy by hand
    (rows for y, columns for x, offsets 1 - o, sin/cos and vx/vy signs), averaged.
    """
    plain = _micro_centerpoint(velocity_gate_mps=0.5)  # with the moving/static map, mirrored back too
    tta = _micro_centerpoint(velocity_gate_mps=0.5, test_flip=True)
    tta.load_state_dict(plain.state_dict())
    cloud = _random_cloud(0)
    batch = torch.zeros(len(cloud), dtype=torch.long)
    with torch.no_grad():
        got = tta(cloud, batch, 1)
        probs, boxes, motions = [], [], []
        for flip_y, flip_x in ((False, False), (True, False), (False, True), (True, True)):
            view = cloud.clone()
            view[:, 1] *= -1 if flip_y else 1
            view[:, 0] *= -1 if flip_x else 1
            out = plain(view, batch, 1)
            p = torch.sigmoid(out["heatmap"])[0].numpy()
            b = out["box"][0].numpy().copy()  # (G, 10, H, W)
            m = torch.sigmoid(out["motion"])[0].numpy()  # (G, 1, H, W)
            if flip_y:
                p, b, m = p[:, ::-1, :], b[:, :, ::-1, :].copy(), m[:, :, ::-1, :]
                b[:, 1] = 1 - b[:, 1]
                b[:, 6] *= -1
                b[:, 9] *= -1
            if flip_x:
                p, b, m = p[:, :, ::-1], b[:, :, :, ::-1].copy(), m[:, :, :, ::-1]
                b[:, 0] = 1 - b[:, 0]
                b[:, 7] *= -1
                b[:, 8] *= -1
            probs.append(p)
            boxes.append(b)
            motions.append(m)
    np.testing.assert_allclose(torch.sigmoid(got["heatmap"])[0].numpy(), np.mean(probs, axis=0), atol=1e-5)
    np.testing.assert_allclose(torch.sigmoid(got["motion"])[0].numpy(), np.mean(motions, axis=0), atol=1e-5)
    np.testing.assert_allclose(got["box"][0].numpy(), np.mean(boxes, axis=0), atol=1e-5)


def test_centerpoint_double_flip_makes_detection_mirror_equivariant():
    """With test_flip, the boxes of the cloud mirrored across x are the mirrored boxes (y, yaw, vy
    negated), score for score.
    """
    tta = _micro_centerpoint(test_flip=True, score_threshold=0.0)
    cloud = _random_cloud(1)
    mirrored = cloud.clone()
    mirrored[:, 1] *= -1
    batch = torch.zeros(len(cloud), dtype=torch.long)
    with torch.no_grad():
        (a,) = tta.detect(tta(cloud, batch, 1))
        (b,) = tta.detect(tta(mirrored, batch, 1))
    key_a = np.lexsort((a.boxes[:, 0], -a.scores))[:50]
    key_b = np.lexsort((b.boxes[:, 0], -b.scores))[:50]
    np.testing.assert_allclose(b.scores[key_b], a.scores[key_a], atol=1e-5)
    expected = a.boxes[key_a].copy()
    expected[:, 1] *= -1
    expected[:, 6] = np.arctan2(-np.sin(expected[:, 6]), np.cos(expected[:, 6]))
    expected[:, 8] *= -1
    np.testing.assert_allclose(
        b.boxes[key_b][:, [0, 1, 2, 3, 4, 5, 7, 8]], expected[:, [0, 1, 2, 3, 4, 5, 7, 8]], atol=1e-3
    )
    np.testing.assert_allclose(np.sin(b.boxes[key_b][:, 6] - expected[:, 6]), 0, atol=1e-3)


def test_double_flip_refuses_an_asymmetric_grid():
    import pytest

    from lt3d.detectors.ops.pillars import PillarGrid

    model = _micro_centerpoint(test_flip=True)
    model.grid = PillarGrid(range_m=(0.0, -12.8, -5.0, 25.6, 12.8, 3.0), pillar_m=0.8)
    with pytest.raises(ValueError, match="symmetric about the sensor"):
        model(_random_cloud(2), torch.zeros(3000, dtype=torch.long), 1)

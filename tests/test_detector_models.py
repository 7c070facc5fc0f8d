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
STATS = ClassStats(np.array([[4.6, 1.9, 1.7] if c in TAX.members("vehicle") else [0.7, 0.6, 1.6] for c in TAX.classes]),
                   np.full(18, -1.0), np.ones(18))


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
    assert t["ind"][0] == iy * model.size_hw[1] + ix and t["code_weight"][0, 0] == 1.0 and t["code_weight"][1].sum() == 0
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
    names = ["car", "truck", "trailer", "bus", "construction_vehicle", "bicycle", "motorcycle", "adult",
             "traffic_cone", "barrier"]
    inst = [i for i in info["instances"] if i["bbox_label_3d"] >= 0]
    boxes = np.array([i["bbox_3d"] + i["velocity"] for i in inst], np.float32)
    labels = np.array([TAX.index(names[i["bbox_label_3d"]]) for i in inst])
    return frame, boxes, labels


def test_models_on_the_real_nuscenes_sweep(nusc_infos):
    frame, boxes, labels = _real_batch(nusc_infos)
    assert frame.points.shape == (34688, 5) and (frame.points[:, 4] == 0).all()
    for model in (CenterPoint(centerpoint_presets()["tiny"], TAX), PointPillars(pointpillars_presets()["tiny"], TAX, STATS)):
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

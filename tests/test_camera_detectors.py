"""Camera detectors (FCOS3D, CenterNet2-lite): ops against brute force, targets round trip, the real
keyframe's images, overfitting a few synthetic frames, the CLI and bad input.
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from helpers import error_lines
from support.references import brute_roi_align, brute_soft_nms
from torch import nn

from lt3d.data.datasets import DatasetSplit
from lt3d.detectors import registry
from lt3d.detectors.base import ClassStats
from lt3d.detectors.contract import TrainRequest
from lt3d.detectors.data.camera_sources import open_camera_source
from lt3d.detectors.data.image_dataset import collate_images, flip_frame
from lt3d.detectors.engine.checkpoint import build_model, load_checkpoint
from lt3d.detectors.engine.detect_camera import run_camera_model
from lt3d.detectors.engine.train import train
from lt3d.detectors.ops.boxes2d import nms_2d, roi_align, soft_nms_2d
from lt3d.detectors.ops.camera_boxes import boxes_from_camera, boxes_to_camera
from lt3d.detectors.types import CameraFrame
from lt3d.geometry import quat_to_matrix
from lt3d.taxonomy import load_taxonomy

TAX = load_taxonomy("nuscenes-lt3d")
STATS = ClassStats(
    np.array([[4.6, 1.9, 1.7] if c in TAX.members("vehicle") else [0.7, 0.6, 1.6] for c in TAX.classes]),
    np.full(18, -1.0),
    np.ones(18),
)
# nuScenes CAM_FRONT_LEFT-like pose: looking sideways, slightly pitched.
POSE = np.eye(4)
POSE[:3, :3] = quat_to_matrix(np.array([[0.6757, -0.6736, 0.2089, -0.2084]]))[0]
POSE[:3, 3] = (410.0, 1180.0, 1.5)


@pytest.mark.parametrize("sampling_ratio", [1, 2])
def test_roi_align_equals_a_brute_force_reference(sampling_ratio):
    rng = np.random.default_rng(0)
    feature = rng.normal(size=(2, 3, 12, 20))
    rois = np.array(
        [[4.0, 3.0, 60.0, 40.0], [-6.0, -5.0, 30.0, 20.0], [100.0, 70.0, 170.0, 110.0], [10.3, 11.7, 14.2, 13.9]]
    )
    batch = np.array([0, 1, 1, 0])
    got = roi_align(
        torch.tensor(feature),
        torch.tensor(rois),
        torch.tensor(batch),
        stride=8,
        output_size=7,
        sampling_ratio=sampling_ratio,
    ).numpy()
    for r in range(len(rois)):
        np.testing.assert_allclose(
            got[r], brute_roi_align(feature[batch[r]], rois[r], 8, 7, sampling_ratio), atol=1e-10
        )


def test_nms_2d_never_suppresses_across_classes():
    rng = np.random.default_rng(1)
    for _ in range(20):
        boxes = rng.uniform(0, 50, (40, 2))
        boxes = np.concatenate([boxes, boxes + rng.uniform(5, 20, (40, 2))], 1)
        scores, labels = rng.random(40), rng.integers(0, 3, 40)
        keep = nms_2d(torch.tensor(boxes), torch.tensor(scores), torch.tensor(labels), 0.3).numpy()
        for c in range(3):  # per class the same as running on that class alone
            alone = np.flatnonzero(labels == c)
            k_alone = nms_2d(
                torch.tensor(boxes[alone]), torch.tensor(scores[alone]), torch.zeros(len(alone), dtype=torch.long), 0.3
            )
            assert sorted(alone[k_alone.numpy()]) == sorted(k for k in keep if labels[k] == c)


@pytest.mark.parametrize("sigma", [0.3, 0.5])
def test_soft_nms_equals_the_papers_loop(sigma):
    """Crowded same-class rows (parked cars), other classes on top, exact duplicates (ties)."""
    rng = np.random.default_rng(7)
    xy = np.concatenate([np.column_stack([np.arange(12) * 9.0, np.full(12, 40.0)]), rng.uniform(0, 150, (48, 2))])
    wh = np.concatenate([np.full((12, 2), 14.0), rng.uniform(4, 40, (48, 2))])
    boxes = np.column_stack([xy, xy + wh])
    boxes = np.concatenate([boxes, boxes[:3]])
    scores = np.round(rng.uniform(0, 1, len(boxes)), 2)  # rounding makes ties
    labels = np.concatenate([np.zeros(12, int), rng.integers(0, 4, 51)])
    keep, kept = soft_nms_2d(torch.tensor(boxes), torch.tensor(scores), torch.tensor(labels), sigma, 0.05)
    expected = brute_soft_nms(boxes, scores, labels, sigma, 0.05)
    assert len(keep) == len(expected) > 40
    np.testing.assert_allclose(kept.numpy(), [s for _, s in expected], rtol=1e-9)
    assert (np.diff(kept.numpy()) <= 0).all()
    # Same kept set; where decayed scores tie, the order among them is free.
    assert sorted(keep.tolist()) == sorted(i for i, _ in expected)
    # Stopping after max_keep picks gives the head of the full result.
    _, head = soft_nms_2d(torch.tensor(boxes), torch.tensor(scores), torch.tensor(labels), sigma, 0.05, max_keep=10)
    np.testing.assert_allclose(head.numpy(), [s for _, s in expected[:10]], rtol=1e-9)
    assert (
        soft_nms_2d(torch.zeros((0, 4)), torch.zeros(0), torch.zeros(0, dtype=torch.long), sigma, 0.05)[0].numel() == 0
    )


def test_camera_box_round_trip_through_a_pitched_camera():
    rng = np.random.default_rng(2)
    centre = POSE[:3, 3] + rng.normal(0, 10, (20, 3))
    lwh, yaw, vel = rng.uniform(0.5, 5, (20, 3)), rng.uniform(-np.pi, np.pi, 20), rng.normal(0, 3, (20, 2))
    cam = boxes_to_camera(centre, lwh, yaw, vel, POSE).astype(np.float64)
    c2, l2, y2, v2 = boxes_from_camera(cam, POSE)
    np.testing.assert_allclose(c2, centre, atol=1e-4)
    np.testing.assert_allclose(np.angle(np.exp(1j * (y2 - yaw))), 0, atol=1e-5)
    np.testing.assert_allclose(v2, vel, atol=1e-5)


def test_fcos3d_targets_decode_back_to_the_box():
    """A 3D box -> FCOS3D targets -> the head's decoding (targets as outputs) -> the same box."""
    cfg = registry.get("fcos3d").presets()["tiny"]
    model = registry.get("fcos3d").build(cfg, TAX, STATS).eval()
    k = np.array([[316.0, 0, 200.0], [0, 316.0, 112.0], [0, 0, 1]])
    box = np.array([[2.0, 0.5, 15.0, 4.4, 1.8, 1.6, 0.7, 1.5, -0.5]], np.float32)  # camera frame
    car = TAX.index("car")
    corners_uv = []
    for sx in (-1, 1):
        for sz in (-1, 1):
            for sy in (-1, 1):
                corners_uv.append(
                    [
                        k[0, 0] * (2 + sx * 2.2) / (15 + sz * 0.9) + 200,
                        k[1, 1] * (0.5 + sy * 0.8) / (15 + sz * 0.9) + 112,
                    ]
                )
    corners_uv = np.array(corners_uv)
    b2d = np.array([[*corners_uv.min(0), *corners_uv.max(0)]], np.float32)
    frame = CameraFrame(
        "s", "CAM_FRONT", np.zeros((225, 400, 3), np.uint8), k, np.eye(4), box, np.array([car]), b2d, np.array([6])
    )
    t = model.targets(frame)
    pos = t["label"] >= 0
    assert pos.sum() >= 1 and set(t["label"][pos]) == {car}
    # Outputs that equal the targets: logits +/-20 for the class, the code itself, the direction bin.
    n = len(t["label"])
    cls = torch.full((1, n, len(model.space.names)), -20.0)
    cls[0, torch.from_numpy(pos), car] = 20.0
    out = {
        "cls": cls,
        "centerness": torch.where(torch.from_numpy(pos), 20.0, -20.0)[None],
        "code": torch.from_numpy(t["code"])[None],
        "dir": torch.nn.functional.one_hot(torch.from_numpy(t["dir"]), 2)[None].float() * 20,
        "attr": torch.zeros(1, n, 8),
    }
    det = model.detect(out, {"intrinsic": torch.tensor(k, dtype=torch.float32)[None]})[0]
    assert len(det.boxes) >= 1 and det.labels[0] == car
    np.testing.assert_allclose(det.boxes[0, :6], box[0, :6], rtol=1e-4, atol=1e-3)
    assert abs(np.angle(np.exp(1j * (det.boxes[0, 6] - box[0, 6])))) < 1e-4
    np.testing.assert_allclose(det.boxes[0, 7:], box[0, 7:], atol=1e-5)


def test_flip_mirrors_image_intrinsics_and_boxes():
    k = np.array([[300.0, 0, 180.0], [0, 300.0, 100.0], [0, 0, 1]])
    image = np.zeros((200, 400, 3), np.uint8)
    image[:, :10] = 255
    box = np.array([[3.0, 1.0, 12.0, 4, 2, 1.5, 0.4, 1.0, 2.0]], np.float32)
    f = CameraFrame(
        "s", "c", image, k, np.eye(4), box, np.array([0]), np.array([[10, 20, 50, 60]], np.float32), np.array([-1])
    )
    g = flip_frame(f)
    assert g.image[:, -10:].min() == 255 and g.intrinsic[0, 2] == 220.0
    np.testing.assert_allclose(g.boxes2d, [[350, 20, 390, 60]])
    # The projected centre mirrors: u' = W - u.
    u = k[0, 0] * box[0, 0] / box[0, 2] + k[0, 2]
    u2 = g.intrinsic[0, 0] * g.boxes[0, 0] / g.boxes[0, 2] + g.intrinsic[0, 2]
    assert u2 == pytest.approx(400 - u)
    assert np.cos(g.boxes[0, 6]) == pytest.approx(-np.cos(box[0, 6]), abs=1e-6)
    assert np.sin(g.boxes[0, 6]) == pytest.approx(np.sin(box[0, 6]), abs=1e-6)


@pytest.mark.slow  # heavier model runs: CI's long tier; the default tier stays under 3 minutes
@pytest.mark.parametrize("name", ["fcos3d", "centernet2"])
def test_models_on_a_real_nuscenes_image(nusc_infos, name):
    """Shapes and a finite loss (and gradients) on the real CAM_FRONT image, with its projected GT."""
    plugin = registry.get(name)
    cfg = plugin.presets()["tiny"]
    source = open_camera_source(DatasetSplit(infos=nusc_infos), cfg.image_wh, taxonomy="nuscenes")
    front = source.cameras.index("CAM_FRONT")
    frame = source.load(front)
    assert frame.image.shape == (225, 400, 3) and len(frame.labels) >= 20  # 47 boxes in CAM_FRONT, most targets
    assert frame.intrinsic[0, 0] == pytest.approx(1266.417 / 4, rel=1e-4)
    tax = load_taxonomy("nuscenes")
    model = plugin.build(cfg, tax, ClassStats(np.ones((10, 3)), np.zeros(10), np.ones(10)))
    item = {
        "image": torch.from_numpy(frame.image).permute(2, 0, 1).contiguous(),
        "intrinsic": torch.from_numpy(frame.intrinsic.astype(np.float32)),
    }
    item.update({k: torch.from_numpy(v) for k, v in model.targets(frame).items()})
    batch = collate_images([item])
    out = model(batch["image"])
    losses = model.loss(out, batch)
    assert torch.isfinite(losses["loss"]) and losses["loss"] > 0
    losses["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


class _Images:
    """A few images of a camera source (an overfitting set)."""

    def __init__(self, source, idx):
        self.source, self.idx = source, list(idx)
        self.taxonomy, self.sample_tokens, self.sweeps_used = source.taxonomy, source.sample_tokens, None

    def __len__(self):
        return len(self.idx)

    def trainable_gt(self, i):
        return self.source.trainable_gt(self.idx[i])

    def load(self, i, with_gt=True):
        return self.source.load(self.idx[i], with_gt)


def _overfit(name, world, tmp_path, steps):
    plugin = registry.get(name)
    cfg = plugin.presets()["tiny"]
    wh = (200, 112)  # half the tiny input: the test world's images are small anyway
    ranges = tuple((lo / 2, hi / 2) for lo, hi in cfg.level_ranges_px)
    cfg = replace(
        cfg,
        image_wh=wh,
        level_ranges_px=ranges,
        flip=False,
        train=replace(
            cfg.train,
            epochs=1,
            batch_size=2,
            samples_per_epoch=2 * steps,
            ema=0.0,
            lr=3e-3,
            cbgs=False,
            warmup_fraction=0.1,
        ),
    )
    source = open_camera_source(DatasetSplit(dataroot=world, split="train"), wh)
    counts = [len(source.trainable_gt(i)[1]) for i in range(len(source))]
    images = _Images(source, np.argsort(counts, kind="stable")[::-1][:2])
    last = train(plugin, cfg, images, TrainRequest(name, "tiny", tmp_path / name, workers=0))
    rows = list(csv.DictReader((tmp_path / name / "metrics.csv").open()))
    assert float(rows[-1]["loss"]) < 0.2 * float(rows[0]["loss"])
    model = build_model(load_checkpoint(name, last))
    return images, run_camera_model(model, images, [0, 1], torch.device("cpu"), 2, 0)


@pytest.mark.train
def test_centernet2_overfits_a_few_frames(world, tmp_path):
    """Recall at IoU 0.5 (right class, score >= 0.3) on the two training images, which an untrained head finds
    boxes only by chance (35 boxes here). The bar has a margin for the machine: the same seed and steps found >= 50 %
    on earlier sessions' machines and 43 % on an AMD Zen 4 (AVX-512) one, where 250 steps give 46 %;
    many of the boxes are a few pixels wide at this input size.
    """
    from lt3d.detectors.ops.boxes2d import box_iou

    images, dets = _overfit("centernet2", world, tmp_path, 150)
    found = []
    for i in (0, 1):
        frame, det = images.load(i), dets[i]
        good = det.scores >= 0.3
        iou = box_iou(torch.tensor(frame.boxes2d), torch.tensor(det.boxes[good])).numpy()
        found.append(((iou >= 0.5) & (frame.labels[:, None] == det.labels[good][None])).any(axis=1))
    recall = np.concatenate(found).mean()
    assert recall >= 0.35, recall


@pytest.mark.train
def test_fcos3d_overfits_a_few_frames(world, tmp_path):
    """Most target boxes found by a same-class detection within 2 m (BEV centre distance)."""
    images, dets = _overfit("fcos3d", world, tmp_path, 150)
    found = []
    for i in (0, 1):
        frame, det = images.load(i), dets[i]
        good = det.scores >= 0.2
        d = np.hypot(
            frame.boxes[:, None, 0] - det.boxes[good][None, :, 0], frame.boxes[:, None, 2] - det.boxes[good][None, :, 2]
        )
        found.append(((d < 2.0) & (frame.labels[:, None] == det.labels[good][None])).any(axis=1))
    recall = np.concatenate(found).mean()
    assert recall >= 0.5, recall


@pytest.mark.slow  # heavier model runs: CI's long tier; the default tier stays under 3 minutes
def test_centernet2_class_score_weight_is_a_weighted_geometric_mean():
    """W = 0 scores every class with the proposal's objectness, w = 1 with the second stage's class
    probability alone, and any w with P(O)^(1-w) P(C|O)^w of the two.
    """
    torch.manual_seed(0)
    cfg = replace(registry.get("centernet2").presets()["tiny"], image_wh=(128, 72))
    weights = registry.get("centernet2").build(cfg, TAX).state_dict()
    image = torch.rand(2, 3, 72, 128)
    scores = {}
    for w in (0.0, 0.5, 0.8, 1.0):
        model = registry.get("centernet2").build(replace(cfg, class_score_weight=w), TAX).eval()
        model.load_state_dict(weights)
        with torch.no_grad():
            out = model(image)
            boxes, roi_batch, scores[w] = model._scored_rois(out)
            objectness = torch.cat([p[1] for p in model.proposals(out, cfg.proposals_test)])
    assert len(boxes) > 50 and (roi_batch.unique() == torch.tensor([0, 1])).all()
    torch.testing.assert_close(scores[0.0], objectness[:, None].expand_as(scores[0.0]))
    for w in (0.5, 0.8):
        torch.testing.assert_close(scores[w], scores[0.0] ** (1 - w) * scores[1.0] ** w)


@pytest.mark.slow  # heavier model runs: CI's long tier; the default tier stays under 3 minutes
@pytest.mark.parametrize("soft_nms_sigma", [0.0, 0.5])
def test_centernet2_test_flip_makes_detection_mirror_equivariant(soft_nms_sigma):
    """With ``test_flip`` the detections of a mirrored image are the mirrored detections of the image
    (an untrained network is not equivariant by itself: without the flip they differ).
    """
    torch.manual_seed(0)
    cfg = replace(
        registry.get("centernet2").presets()["tiny"],
        image_wh=(128, 72),
        score_threshold=0.0 if not soft_nms_sigma else 1e-3,
        soft_nms_sigma=soft_nms_sigma,
    )

    def detect(config, images):
        model = registry.get("centernet2").build(config, TAX).eval()
        model.load_state_dict(weights)
        with torch.no_grad():
            return model.detect(model(images))[0]

    weights = registry.get("centernet2").build(cfg, TAX).state_dict()
    image = torch.rand(1, 3, 72, 128)

    def mirrored_sorted(det, mirror):
        boxes = det.boxes.astype(np.float64)
        if mirror:
            boxes = np.stack([128 - boxes[:, 2], boxes[:, 1], 128 - boxes[:, 0], boxes[:, 3]], axis=1)
        order = np.lexsort((boxes[:, 0], boxes[:, 1], det.labels, -det.scores))
        return boxes[order], det.scores[order], det.labels[order]

    flip_cfg = replace(cfg, test_flip=True)
    for config, equivariant in ((flip_cfg, True), (cfg, False)):
        plain = mirrored_sorted(detect(config, image), mirror=False)
        mirrored = mirrored_sorted(detect(config, image.flip(-1)), mirror=True)
        assert len(plain[0]) > 10
        same = (
            len(plain[0]) == len(mirrored[0])
            and np.allclose(plain[0], mirrored[0], atol=1e-3)
            and np.allclose(plain[1], mirrored[1], atol=1e-6)
            and (plain[2] == mirrored[2]).all()
        )
        assert same == equivariant


def test_centernet2_cascade_of_copies_without_refinement_is_the_single_stage():
    """The oracle is the one-stage model: a cascade whose later stages are copies of the first stage
    with a zero box layer pools the same boxes, gets the same class probabilities (their mean is
    each) and keeps the boxes, so it detects what the one-stage model detects. A one-stage
    checkpoint has no cascade weights (old checkpoints load).
    """
    torch.manual_seed(0)
    plugin = registry.get("centernet2")
    cfg = replace(plugin.presets()["tiny"], image_wh=(128, 72), score_threshold=0.0)
    single = plugin.build(cfg, TAX).eval()
    assert not any(k.startswith("cascade.") for k in single.state_dict())
    cascade = plugin.build(replace(cfg, cascade_ious=(0.6, 0.7)), TAX).eval()
    missing, unexpected = cascade.load_state_dict(single.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("cascade.") for k in missing)
    for stage in cascade.cascade:
        stage.fc.load_state_dict(single.roi_fc.state_dict())
        stage.cls.load_state_dict(single.roi_cls.state_dict())
        nn.init.zeros_(stage.box.weight)
        nn.init.zeros_(stage.box.bias)
    image = torch.rand(2, 3, 72, 128)
    with torch.no_grad():
        want, got = single.detect(single(image)), cascade.detect(cascade(image))
    assert sum(len(d.boxes) for d in want) > 20
    for a, b in zip(want, got):
        np.testing.assert_allclose(b.boxes, a.boxes, atol=1e-4)
        np.testing.assert_allclose(b.scores, a.scores, rtol=1e-5)
        assert (a.labels == b.labels).all()


def test_centernet2_cascade_trains_every_stage(world):
    """One loss of a three-stage cascade on real frames: finite, and every stage gets gradients."""
    from lt3d.detectors.data.image_dataset import ImageTrainingSet, collate_images

    torch.manual_seed(0)
    plugin = registry.get("centernet2")
    cfg = plugin.presets()["tiny"]
    cfg = replace(
        cfg,
        image_wh=(200, 112),
        level_ranges_px=tuple((lo / 2, hi / 2) for lo, hi in cfg.level_ranges_px),
        cascade_ious=(0.6, 0.7),
    )
    model = plugin.build(cfg, TAX).train()
    source = open_camera_source(DatasetSplit(dataroot=world, split="train"), cfg.image_wh)
    counts = [len(source.trainable_gt(i)[1]) for i in range(len(source))]
    items = ImageTrainingSet(source, model.targets, flip=False, seed=0)
    batch = collate_images([items[int(i)] for i in np.argsort(counts, kind="stable")[::-1][:2]])
    losses = model.loss(model(batch["image"]), batch)
    assert torch.isfinite(losses["loss"]) and losses["roi_box"] > 0
    losses["loss"].backward()
    for stage in model.cascade:
        assert stage.cls.weight.grad.abs().sum() > 0 and stage.box.weight.grad.abs().sum() > 0


def test_centernet2_cascade_ious_must_increase_from_fg_iou():
    with pytest.raises(ValueError, match="cascade_ious must increase"):
        replace(registry.get("centernet2").presets()["tiny"], cascade_ious=(0.7, 0.6))


@pytest.fixture(scope="module")
def camera_runs(world, tmp_path_factory):
    """One-step training runs of both camera detectors (for the CLI tests)."""
    from lt3d.cli import main

    root = tmp_path_factory.mktemp("camruns")
    for name in ("fcos3d", "centernet2"):
        try:
            main(
                [
                    "train",
                    name,
                    "--dataroot",
                    str(world),
                    "-o",
                    str(root / name),
                    "--preset",
                    "tiny",
                    "--epochs",
                    "1",
                    "--samples-per-epoch",
                    "4",
                    "--batch-size",
                    "2",
                    "--workers",
                    "0",
                ]
            )
        except SystemExit as exc:
            assert not exc.code
    return root


@pytest.mark.train
def test_detect_writes_valid_camera_tables(camera_runs, world, tmp_path, run_cli):
    from lt3d.tables.io import read_parquet
    from lt3d.tables.schema import TableKind

    for name, kind, extra in (
        ("fcos3d", TableKind.BOXES3D, ()),
        ("centernet2", TableKind.BOXES2D, ()),
        ("centernet2", TableKind.BOXES2D, ("--test-flip", "--soft-nms-sigma", "0.5", "--class-score-weight", "0.8")),
    ):
        out = tmp_path / f"{name}{len(extra)}.parquet"
        code, _, err = run_cli(
            "detect",
            name,
            "--checkpoint",
            camera_runs / name / "last.pt",
            "--dataroot",
            world,
            "--split",
            "val",
            "--score-threshold",
            "0.0",
            *extra,
            "-o",
            out,
        )
        assert code == 0, err
        table = read_parquet(out, kind)
        assert len(table.samples) == 4 and len(table) > 0
        prov = table.provenance[-1]
        assert prov["detector"] == name and len(prov["checkpoint_sha256"]) == 64
        if kind is TableKind.BOXES3D:
            assert table.frame.value == "global" and table.has("camera")
            assert set(table.col("camera")) <= {
                "CAM_FRONT",
                "CAM_FRONT_LEFT",
                "CAM_FRONT_RIGHT",
                "CAM_BACK",
                "CAM_BACK_LEFT",
                "CAM_BACK_RIGHT",
            }
        else:
            x1, x2 = table.col("x1"), table.col("x2")
            assert (x2 >= x1).all() and x1.min() >= 0 and x2.max() <= 160  # the world's 160x90 images


@pytest.mark.train
def test_detect_on_the_real_keyframe_six_images(nusc_infos, camera_runs, tmp_path, run_cli):
    for name in ("fcos3d", "centernet2"):
        out = tmp_path / f"{name}.parquet"
        code, stdout, err = run_cli(
            "detect",
            name,
            "--checkpoint",
            camera_runs / name / "last.pt",
            "--infos",
            nusc_infos,
            "--score-threshold",
            "0.0",
            "-o",
            out,
        )
        assert code == 0, err
        data = pq.read_table(out)
        meta = json.loads(data.schema.metadata[b"lt3d.samples"])
        assert meta == ["ca9a282c9e77460f8360f564131a8af5"]
        if name == "centernet2":
            cams = set(data.column("camera").to_pylist())
            assert cams == {
                "CAM_FRONT",
                "CAM_FRONT_LEFT",
                "CAM_FRONT_RIGHT",
                "CAM_BACK",
                "CAM_BACK_LEFT",
                "CAM_BACK_RIGHT",
            }
            assert max(data.column("x2").to_pylist()) <= 1600 and max(data.column("y2").to_pylist()) <= 900


@pytest.mark.train
def test_camera_bad_input(camera_runs, world, tmp_path, run_cli):
    # A checkpoint of another detector.
    code, _, err = run_cli(
        "detect",
        "centernet2",
        "--checkpoint",
        camera_runs / "fcos3d" / "last.pt",
        "--dataroot",
        world,
        "-o",
        tmp_path / "x.parquet",
    )
    assert code == 1 and "a checkpoint of detector 'fcos3d'" in err and not (tmp_path / "x.parquet").exists()
    # Camera files missing for the split.
    import shutil

    broken = tmp_path / "world"
    shutil.copytree(world, broken)
    victim = sorted((broken / "samples" / "CAM_BACK").iterdir())[0]
    victim.unlink()
    code, _, err = run_cli(
        "detect",
        "fcos3d",
        "--checkpoint",
        camera_runs / "fcos3d" / "last.pt",
        "--dataroot",
        broken,
        "--split",
        "all",
        "-o",
        tmp_path / "y.parquet",
    )
    assert code == 1 and "camera images of the split are missing" in err and victim.name in err
    assert len(error_lines(err)) == 1 and not (tmp_path / "y.parquet").exists()
    # An unreadable image: named.
    victim.write_bytes(b"not a jpeg")
    code, _, err = run_cli(
        "detect",
        "fcos3d",
        "--checkpoint",
        camera_runs / "fcos3d" / "last.pt",
        "--dataroot",
        broken,
        "--split",
        "all",
        "-o",
        tmp_path / "y.parquet",
    )
    assert code == 1 and f"{victim}: not a readable image" in err and not (tmp_path / "y.parquet").exists()
    # ... also when a data-loader worker reads it (the worker's traceback is not shown).
    code, _, err = run_cli(
        "detect",
        "fcos3d",
        "--checkpoint",
        camera_runs / "fcos3d" / "last.pt",
        "--dataroot",
        broken,
        "--split",
        "all",
        "--workers",
        "1",
        "-o",
        tmp_path / "y.parquet",
    )
    assert code == 1 and error_lines(err) == [f"error: {victim}: not a readable image"], err
    # The test-time flip is CenterNet2-lite's alone.
    code, _, err = run_cli(
        "detect",
        "fcos3d",
        "--checkpoint",
        camera_runs / "fcos3d" / "last.pt",
        "--dataroot",
        world,
        "--test-flip",
        "-o",
        tmp_path / "f.parquet",
    )
    assert code == 1 and "--test-flip: fcos3d has no such setting" in err and not (tmp_path / "f.parquet").exists()
    code, _, err = run_cli(
        "detect",
        "centernet2",
        "--checkpoint",
        camera_runs / "centernet2" / "last.pt",
        "--dataroot",
        world,
        "--class-score-weight",
        "1.5",
        "-o",
        tmp_path / "f.parquet",
    )
    assert (
        code == 1 and "--class-score-weight must be in [0, 1], got 1.5" in err and not (tmp_path / "f.parquet").exists()
    )
    # 2D output goes to Parquet or a COCO detections file (what write_detections writes); another
    # extension is refused before any work.
    code, _, err = run_cli(
        "detect",
        "centernet2",
        "--checkpoint",
        camera_runs / "centernet2" / "last.pt",
        "--dataroot",
        world,
        "-o",
        tmp_path / "z.feather",
    )
    assert code == 1 and "boxes2d" in err and not (tmp_path / "z.feather").exists()
    code, _, err = run_cli(
        "detect",
        "centernet2",
        "--checkpoint",
        camera_runs / "centernet2" / "last.pt",
        "--dataroot",
        world,
        "--score-threshold",
        "0",
        "-o",
        tmp_path / "z.json",
    )
    coco = json.loads((tmp_path / "z.json").read_text())
    assert code == 0 and {"images", "annotations", "categories"} <= set(coco) and len(coco["annotations"]) > 0, err
    assert all(len(a["bbox"]) == 4 and "score" in a for a in coco["annotations"])

"""Frozen configuration dataclasses shared by the detectors (no string-typed config trees).

Each detector has its own frozen config (model sizes + a ``TrainConfig``) and three presets:
``tiny`` (CPU, trains in minutes: the demo, the tests, the bundled weights), ``small`` (CPU, about
an hour) and ``full`` (the published sizes, for a GPU). CLI flags override preset fields with
``dataclasses.replace``; the resolved config is stored in every checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, get_type_hints

from lt3d.detectors.models.backbone import BackboneConfig
from lt3d.detectors.models.resnet import ResNetConfig
from lt3d.detectors.ops.pillars import PillarGrid

PRESETS = ("tiny", "small", "full")


@dataclass(frozen=True)
class AugmentConfig:
    """Global augmentation of a training frame (points and boxes together).

    Attributes:
        rotation_rad: uniform rotation about +z in [-r, r].
        scale: uniform scaling range.
        flip: random flips across the x and y axes (each with probability 0.5).
        paste_per_class: ground-truth copy-paste: objects pasted per frame for each class group
            (Many, Medium, Few); 0 switches pasting off for that group.
        paste_min_points: objects with fewer points are not put in the paste database.
    """

    rotation_rad: float = 0.785
    scale: tuple[float, float] = (0.95, 1.05)
    flip: bool = True
    paste_per_class: tuple[int, int, int] = (0, 2, 3)
    paste_min_points: int = 5


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and sampling.

    Attributes:
        epochs: passes over the (class-balanced) sample list.
        batch_size: samples per step (per process under DDP).
        lr: peak learning rate of the one-cycle schedule (AdamW).
        weight_decay: AdamW weight decay.
        cbgs: class-balanced grouping and sampling of training samples.
        cbgs_off_last: train the last K epochs on the plain sample list.
        samples_per_epoch: samples drawn per epoch (None: the whole list once).
        warmup_fraction: share of the steps spent rising to ``lr`` (the one-cycle ``pct_start``).
        ema: decay of an exponential moving average of the weights, which is what the checkpoint's
            ``model`` holds (0: off); the decay ramps up as ``min(ema, (1 + step) / (10 + step))``.
        grad_clip: gradient-norm clip.
        nsweeps: LiDAR sweeps aggregated per sample (capped at what the dataset has).
    """

    epochs: int = 20
    batch_size: int = 4
    lr: float = 2e-3
    weight_decay: float = 0.01
    cbgs: bool = True
    cbgs_off_last: int = 0
    samples_per_epoch: int | None = None
    warmup_fraction: float = 0.4
    ema: float = 0.0
    grad_clip: float = 35.0
    nsweeps: int = 10
    augment: AugmentConfig = AugmentConfig()


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as plain JSON-able data (tuples become lists)."""
    result: dict[str, Any] = json.loads(json.dumps(dataclasses.asdict(cfg)))
    return result


def _tuples(value: Any) -> Any:
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild a (nested) frozen config dataclass from ``to_dict`` output; unknown keys are errors."""
    hints = get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {sorted(unknown)}")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if isinstance(hint, type) and is_dataclass(hint):
            kwargs[name] = from_dict(hint, value)
        elif isinstance(value, list):
            kwargs[name] = _tuples(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


@dataclass(frozen=True)
class LidarDetectorConfig:
    """What every LiDAR detector's config has; each detector's config adds its head's fields.

    Attributes:
        grid: the pillar grid.
        backbone: BEV encoder sizes.
        hierarchy: also supervise coarse classes and ``object`` (22 outputs on nuScenes-LT3D).
        inference_variant: ``fine`` | ``object`` | ``coarse`` | ``both`` (see ``hierarchy``).
        score_threshold: boxes scoring lower are dropped.
        max_candidates: candidates decoded per sample before NMS.
        nms_iou: rotated-BEV IoU above which a lower-scoring box of the same class is suppressed.
        max_boxes: boxes kept per sample (the nuScenes limit is 500).
        train: optimisation, sampling and augmentation.
    """

    grid: PillarGrid = PillarGrid()
    backbone: BackboneConfig = BackboneConfig()
    hierarchy: bool = True
    inference_variant: str = "fine"
    score_threshold: float = 0.1
    max_candidates: int = 1000
    nms_iou: float = 0.2
    max_boxes: int = 500
    train: TrainConfig = field(default_factory=TrainConfig)


def cpu_presets() -> dict[str, tuple[BackboneConfig, TrainConfig]]:
    """The encoder and training settings the CPU presets of both LiDAR detectors share:
    {preset: (BackboneConfig, TrainConfig)} for ``tiny`` and ``small``.
    """
    # 3 sweeps: 6 were tried for the velocity head (2026-12-17) and did not move it (held-out car
    # velocity error 4.65 vs 4.67 m/s), at 14% more training time and a slower demo world.
    tiny_train = TrainConfig(
        epochs=3, batch_size=4, lr=3e-3, samples_per_epoch=560, nsweeps=3, warmup_fraction=0.15, ema=0.995
    )
    return {
        "tiny": (
            BackboneConfig(
                pillar_channels=32, channels=(48, 96, 128), layers=(1, 2, 2), neck_channels=32, lag_scale=10.0
            ),
            tiny_train,
        ),
        "small": (
            BackboneConfig(
                pillar_channels=48, channels=(64, 128, 160), layers=(2, 3, 3), neck_channels=48, lag_scale=10.0
            ),
            dataclasses.replace(tiny_train, epochs=6, lr=2e-3, samples_per_epoch=1200),
        ),
    }


@dataclass(frozen=True)
class CameraDetectorConfig:
    """What every camera detector's config has (``nsweeps`` and ``augment`` of its ``TrainConfig``
    are unused: images are flipped left-right at random when ``flip`` is on).

    Attributes:
        encoder: ResNet + FPN sizes (``lt3d.detectors.models.resnet``).
        image_wh: input size; images are resized to it and the intrinsics scaled to match.
        hierarchy: also supervise coarse classes and ``object``.
        inference_variant: ``fine`` | ``object`` | ``coarse`` | ``both``.
        level_ranges_px: per FPN level, the (low, high) object size it is responsible for, pixels
            of the input image.
        score_threshold: detections scoring lower are dropped.
        nms_iou: IoU above which a lower-scoring detection of the same class is suppressed.
        max_boxes: detections kept per image (2D) or sample (3D).
        flip: random horizontal flips in training.
        train: optimisation and sampling.
    """

    encoder: ResNetConfig = ResNetConfig()
    image_wh: tuple[int, int] = (400, 225)
    hierarchy: bool = True
    inference_variant: str = "fine"
    level_ranges_px: tuple[tuple[float, float], ...] = ((0.0, 40.0), (40.0, 80.0), (80.0, 1e5))
    score_threshold: float = 0.05
    nms_iou: float = 0.5
    max_boxes: int = 100
    flip: bool = True
    train: TrainConfig = field(default_factory=TrainConfig)


def camera_train_presets(
    tiny_epochs: int, tiny_images: int, small_epochs: int, small_images: int
) -> dict[str, TrainConfig]:
    """Training settings of a camera detector's presets: ``tiny`` and ``small`` schedules (epochs x
    images per epoch), each sized from the detector's measured training throughput on 2 cores to
    fit its budget (``tiny`` 10 minutes, ``small`` 60).
    """
    tiny = TrainConfig(
        epochs=tiny_epochs,
        batch_size=8,
        lr=2e-3,
        samples_per_epoch=tiny_images,
        warmup_fraction=0.1,
        ema=0.998,
        nsweeps=0,
        cbgs=True,
    )
    return {
        "tiny": tiny,
        "small": dataclasses.replace(tiny, epochs=small_epochs, samples_per_epoch=small_images),
        "full": TrainConfig(epochs=12, batch_size=16, lr=2e-3, warmup_fraction=0.05, nsweeps=0),
    }

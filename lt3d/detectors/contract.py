"""The detector plug-in contract: the protocol a plug-in class satisfies and the values the engine
and a plug-in hand each other (a loaded checkpoint, a training request and its steps, evaluation
during training, the distributed context).

These live below both the engine (``lt3d.detectors.engine``) and the plug-ins'
shared hooks (``lt3d.detectors.plugin``), so each names the other's types without importing it.
A plug-in class (registered in ``lt3d.detectors.registry``, or through the ``lt3d.detectors``
entry-point group by another package) satisfies ``DetectorPlugin``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

from lt3d.detectors.base import ClassStats
from lt3d.errors import LT3DError
from lt3d.tables.gt_dir import GTDir
from lt3d.tables.schema import TableKind
from lt3d.taxonomy import Taxonomy

if TYPE_CHECKING:
    import torch

    from lt3d.data.datasets import DatasetSplit
    from lt3d.tables.table import Table

# The groups evaluation during training records, and the split headline figures are reported on.
GROUPS = ("Many", "Medium", "Few", "All")
REPORTED_SPLIT = "test"


# A training set and its collate function (batches of stacked fields).
TrainingData = tuple["torch.utils.data.Dataset[dict[str, Any]]", Callable[[list[dict[str, Any]]], dict[str, Any]]]


@runtime_checkable
class DetectorPlugin(Protocol):
    """What a registered detector class provides (class attributes and static/class methods)."""

    name: ClassVar[str]
    modality: ClassVar[str]  # "lidar" or "camera": what it reads (shown by `lt3d-fuse detectors`)
    unit: ClassVar[str]  # one detection input: "sample" (a LiDAR sweep stack) or "image"
    output_kind: ClassVar[TableKind]
    config_cls: ClassVar[type]
    description: ClassVar[str]

    @staticmethod
    def presets() -> dict[str, Any]: ...

    # ``cfg`` is the plug-in's own ``config_cls`` instance; a source is what its ``open_source`` opens.
    @staticmethod
    def build(cfg: Any, taxonomy: Taxonomy, class_stats: ClassStats | None = None) -> torch.nn.Module: ...

    @classmethod
    def open_source(
        cls, cfg: Any, dataset: DatasetSplit, *, taxonomy: Taxonomy | str = "nuscenes-lt3d", with_gt: bool = True
    ) -> Any: ...

    @classmethod
    def training_set(cls, model: Any, cfg: Any, source: Any, request: TrainRequest, ctx: Dist) -> TrainingData: ...

    @staticmethod
    def model_inputs(batch: dict[str, Any]) -> tuple[Any, ...]: ...

    @staticmethod
    def detect(ck: LoadedCheckpoint, source: Any, **options: Any) -> Table | None: ...


@dataclass(frozen=True)
class LoadedCheckpoint:
    path: Path
    sha256: str
    payload: dict[str, Any]
    config: Any  # the detector's config dataclass (its plug-in's config_cls)
    taxonomy: Taxonomy
    class_stats: ClassStats | None
    plugin: type[DetectorPlugin]


@dataclass(frozen=True)
class TrainRequest:
    """What ``lt3d-fuse train`` asks for (the model config is already resolved)."""

    detector: str
    preset: str
    run_dir: Path
    device: str = "cpu"
    workers: int = 2
    seed: int = 0
    resume: bool = False
    # Called on rank 0 after every optimiser step (a progress bar: lt3d.cli.progress.TrainProgress)
    progress: Callable[[TrainStep], None] | None = None
    # Called on rank 0 with each line worth telling: a resume, a validation, a finished run
    say: Callable[[str], None] | None = None
    validation: Validation | None = None  # evaluation during training (engine/validation.py)
    amp: bool = False  # mixed precision: fp16 + GradScaler on CUDA, bf16 autocast on CPU
    log: str = "csv"  # "tensorboard": also TensorBoard event files (engine/scalars.py)
    # Also write last.pt every this many steps within an epoch (0: at epoch ends only); a resume
    # from such a checkpoint continues mid-epoch, skipping the batches its epoch has had.
    checkpoint_every: int = 0


@dataclass(frozen=True)
class TrainStep:
    """One optimiser step of a training, as ``TrainRequest.progress`` is told of it: ``step`` of
    ``total_steps`` (counted over the whole run, a resumed one included), in ``epoch`` (1-based)
    of ``epochs``; ``epoch_end`` on an epoch's last step.
    """

    epoch: int
    epochs: int
    step: int
    total_steps: int
    loss: float
    parts: dict[str, float]
    samples_per_s: float
    epoch_end: bool


@dataclass(frozen=True)
class Validation:
    """``source``: the split's detector source (the training source's kind); ``gt``: its GT
    (``gt``/``frames``/``bike_racks`` for 3D, ``cameras``/``gt2d`` for 2D); ``eval_every``:
    epochs between evaluations (the last epoch is always evaluated); ``best_metric``: the group
    whose value picks ``best.pt``; ``val_split``: its name, for messages.
    """

    source: object
    gt: GTDir
    eval_every: int
    best_metric: str = "All"
    val_split: str = "val"

    def __post_init__(self) -> None:
        check_validation_options(self.eval_every, self.best_metric, self.val_split)

    def due(self, epoch: int, epochs: int) -> bool:
        """Whether to evaluate after ``epoch`` (1-based) of ``epochs``."""
        return epoch % self.eval_every == 0 or epoch == epochs


def check_validation_options(eval_every: int, best_metric: str, val_split: str) -> None:
    """A ``Validation``'s settings, checked before any data is read."""
    if eval_every < 1:
        raise LT3DError(f"`eval_every` must be >= 1, got {eval_every}")
    if best_metric not in GROUPS:
        raise LT3DError(f"`best_metric` must be one of {', '.join(GROUPS)}, got '{best_metric}'")
    if val_split == REPORTED_SPLIT:
        raise LT3DError(
            f"`val_split='{REPORTED_SPLIT}'`: the test split is where figures are reported; evaluate "
            "during training on val (settings are chosen there)"
        )


@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

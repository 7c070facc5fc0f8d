"""The plug-ins' shared engine hooks. A plug-in class satisfies ``DetectorPlugin``
(``lt3d.detectors.contract``); the engine and the commands never switch on its modality: they
ask it to open its data source, build its training set, turn a batch into its model's forward
arguments and run detection. ``LidarPlugin`` and ``CameraPlugin``
implement those four for point-cloud and image detectors; a plug-in subclasses one and adds its
``name``, ``config_cls``, ``presets()`` and ``build()`` (the model contract:
``lt3d.detectors.base``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

from lt3d.tables.schema import TableKind

if TYPE_CHECKING:
    from lt3d.data.datasets import DatasetSplit
    from lt3d.detectors.contract import Dist, LoadedCheckpoint, TrainingData, TrainRequest
    from lt3d.detectors.data.camera_sources import CameraSource
    from lt3d.detectors.data.sources import LidarSource
    from lt3d.tables.table import Table
    from lt3d.taxonomy import Taxonomy


class LidarPlugin:
    """The four engine hooks for point-cloud detectors (a model of ``lt3d.detectors.base``)."""

    modality: ClassVar[str] = "lidar"
    unit: ClassVar[str] = "sample"
    output_kind: ClassVar[TableKind] = TableKind.BOXES3D

    @classmethod
    def open_source(
        cls, cfg: Any, dataset: DatasetSplit, *, taxonomy: Taxonomy | str = "nuscenes-lt3d", with_gt: bool = True
    ) -> LidarSource:
        """A LiDAR source (nuScenes format, infos or AV2) aggregating ``cfg.train.nsweeps`` sweeps;
        GT is read on demand, so ``with_gt`` costs nothing either way.
        """
        from lt3d.detectors.data.sources import open_source

        return open_source(dataset, cfg.train.nsweeps, taxonomy)

    @classmethod
    def training_set(cls, model: Any, cfg: Any, source: LidarSource, request: TrainRequest, ctx: Dist) -> TrainingData:
        """LiDAR frames with copy-paste (its database built once, by rank 0, in the run folder) and
        the global augmentation; returns (dataset, collate).
        """
        import numpy as np

        from lt3d.detectors.data.dataset import TrainingSet, collate
        from lt3d.detectors.data.paste import PasteDatabase, database_key, paste_counts
        from lt3d.detectors.engine import distributed

        tcfg = cfg.train
        paste_db = None
        per_class = paste_counts(source.taxonomy, tcfg.augment.paste_per_class)
        if per_class.any():
            db_path = request.run_dir / "paste_db.npz"
            classes = np.flatnonzero(per_class)
            key = database_key(source, tcfg.augment.paste_min_points, classes)
            if ctx.is_main and not PasteDatabase.built_from(db_path, key):
                request.run_dir.mkdir(parents=True, exist_ok=True)
                PasteDatabase.build(
                    source, list(range(len(source))), tcfg.augment.paste_min_points, classes, workers=request.workers
                ).save(db_path, key)
            distributed.barrier(ctx)
            paste_db = PasteDatabase.load(db_path)
        return TrainingSet(source, model.targets, model.grid, tcfg.augment, paste_db, per_class, request.seed), collate

    @staticmethod
    def model_inputs(batch: dict[str, Any]) -> tuple[Any, ...]:
        """(points, batch_index, batch_size): the forward arguments of a LiDAR model."""
        return batch["points"], batch["batch_index"], batch["batch_size"]

    @staticmethod
    def detect(ck: LoadedCheckpoint, source: LidarSource, **options: Any) -> Table | None:
        from lt3d.detectors.engine.detect import detect

        return detect(ck, source, **options)


class CameraPlugin:
    """The four engine hooks for image detectors (nuScenes-format images or infos)."""

    modality: ClassVar[str] = "camera"
    unit: ClassVar[str] = "image"

    @classmethod
    def open_source(
        cls, cfg: Any, dataset: DatasetSplit, *, taxonomy: Taxonomy | str = "nuscenes-lt3d", with_gt: bool = True
    ) -> CameraSource:
        """The split's camera images, resized to ``cfg.image_wh``, with their GT when ``with_gt``."""
        from lt3d.detectors.data.camera_sources import open_camera_source

        return open_camera_source(dataset, cfg.image_wh, taxonomy=taxonomy, with_gt=with_gt)

    @classmethod
    def training_set(cls, model: Any, cfg: Any, source: CameraSource, request: TrainRequest, ctx: Dist) -> TrainingData:
        """Images with horizontal flips (``cfg.flip``); returns (dataset, collate)."""
        from lt3d.detectors.data.image_dataset import ImageTrainingSet, collate_images

        return ImageTrainingSet(source, model.targets, cfg.flip, request.seed), collate_images

    @staticmethod
    def model_inputs(batch: dict[str, Any]) -> tuple[Any, ...]:
        """(images,): the forward arguments of a camera model."""
        return (batch["image"],)

    @staticmethod
    def detect(ck: LoadedCheckpoint, source: CameraSource, **options: Any) -> Table | None:
        from lt3d.detectors.engine.detect_camera import detect_images

        return detect_images(ck, source, **options)

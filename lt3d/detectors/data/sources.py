"""LiDAR sources: one interface over a nuScenes-format dataroot, mmdet3d infos and AV2 logs.

A source has ``sample_tokens`` (the split, in order), ``frame`` (the output table's frame),
``taxonomy``, ``sensor_to_output(i)`` (4x4) and ``load(i) -> LidarFrame`` (points with the
time-lag channel, the sensor-to-output pose and, where the dataset has them, GT boxes in the
sensor frame).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lt3d.detectors.types import LidarFrame
from lt3d.errors import LT3DError
from lt3d.tables.schema import Frame
from lt3d.taxonomy import Taxonomy, load_taxonomy

if TYPE_CHECKING:
    from lt3d.data.datasets import DatasetSplit


class NuScenesLidarSource:
    """Keyframes of a split of a nuScenes-format dataset (real nuScenes or the synthetic world).

    GT boxes without LiDAR points are left out of the training targets, as mmdet3d's
    ``use_valid_flag`` does (the evaluator drops them from the GT too).

    Args:
        dataroot, version: the dataset (``NuScenesDataset``).
        split: a split name or scene-list file (``NuScenesDataset.split_samples``).
        nsweeps: sweeps to aggregate; capped at what the dataset has per keyframe.
        taxonomy: label taxonomy of the GT (and of the model).
        check_files: fail up front, naming a file, when a keyframe's LiDAR file is missing.
    """

    frame = Frame.GLOBAL

    def __init__(
        self,
        dataroot: str | Path,
        version: str,
        split: str,
        nsweeps: int,
        taxonomy: Taxonomy | str = "nuscenes-lt3d",
        check_files: bool = True,
    ):
        from lt3d.data.nuscenes import LIDAR, NuScenesDataset

        self.ds = NuScenesDataset(dataroot, version)
        self.taxonomy = load_taxonomy(taxonomy) if isinstance(taxonomy, str) else taxonomy
        self.sample_tokens = self.ds.split_samples(split)
        if not self.sample_tokens:
            raise LT3DError(f"split '{split}' has no samples in {dataroot} ({version})")
        self.nsweeps = nsweeps
        if check_files:
            rows = self.ds.keyframe[LIDAR][self.ds.sample.many(self.sample_tokens)]
            missing = [self.ds.dataroot / self.ds.sd_filename[r] for r in rows if r >= 0]
            missing = [p for p in missing if not p.is_file()]
            if (rows < 0).any() or missing:
                what = str(missing[0]) if missing else "no LIDAR_TOP keyframe"
                raise LT3DError(
                    f"{dataroot}: {len(missing) + int((rows < 0).sum())} of {len(rows)} samples of split "
                    f"'{split}' have no LiDAR file (first: {what})"
                )
        self.sweeps_used = min(nsweeps, self.ds.sweeps_available(self.sample_tokens[0]))

    def __len__(self) -> int:
        return len(self.sample_tokens)

    def load(self, i: int, with_gt: bool = True) -> LidarFrame:
        token = self.sample_tokens[i]
        points = self.ds.lidar_points(token, self.nsweeps)
        boxes, labels = self.trainable_gt(i) if with_gt else (None, None)
        return LidarFrame(token, points, self.ds.lidar_to_global(token), boxes, labels)

    def sensor_to_output(self, i: int) -> np.ndarray:
        return self.ds.lidar_to_global(self.sample_tokens[i])

    def trainable_gt(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Sample i's GT boxes (M,9) and labels (M,) in the sensor frame, without the boxes that
        hold no LiDAR point (no point cloud is read).
        """
        gt = self.ds.gt_boxes_lidar(self.sample_tokens[i], self.taxonomy)
        keep = gt.num_lidar_pts != 0
        return gt.boxes[keep], gt.labels[keep]


class InfosLidarSource:
    """Samples of an mmdet3d infos JSON (the real nuScenes keyframe in ``../shared``): one sweep
    each (the infos list no sweeps), time lag 0; no GT for training (10-class boxes only).
    """

    frame = Frame.GLOBAL

    def __init__(self, path: str | Path, taxonomy: Taxonomy | str = "nuscenes-lt3d"):
        from lt3d.data.mmdet3d_infos import load_infos_document

        path = Path(path)
        self.infos = load_infos_document(path)["data_list"]
        self.root = path.parent
        self.taxonomy = load_taxonomy(taxonomy) if isinstance(taxonomy, str) else taxonomy
        self.sample_tokens = [info["token"] for info in self.infos]
        if not self.sample_tokens:
            raise LT3DError(f"{path}: no samples")
        self.sweeps_used = 1
        for info in self.infos:
            if not self._lidar_path(info).is_file():
                raise LT3DError(f"{path}: LiDAR file {self._lidar_path(info)} of sample {info['token']} is missing")

    def _lidar_path(self, info: dict[str, Any]) -> Path:
        from lt3d.data.mmdet3d_infos import infos_file

        return infos_file(self.root, info["lidar_points"]["lidar_path"], "LIDAR_TOP")

    def __len__(self) -> int:
        return len(self.infos)

    def load(self, i: int, with_gt: bool = False) -> LidarFrame:
        info = self.infos[i]
        path = self._lidar_path(info)
        try:
            pts = np.fromfile(path, dtype=np.float32).reshape(-1, 5).copy()
        except (OSError, ValueError) as exc:
            raise LT3DError(f"{path}: not a readable N x 5 float32 point cloud ({exc})") from None
        pts[:, 4] = 0.0  # the file's fifth column is the ring index; a single sweep has lag 0
        return LidarFrame(info["token"], pts, self.sensor_to_output(i))

    def sensor_to_output(self, i: int) -> np.ndarray:
        info = self.infos[i]
        return np.asarray(info["ego2global"], dtype=np.float64) @ np.asarray(
            info["lidar_points"]["lidar2ego"], dtype=np.float64
        )


class AV2LidarSource:
    """Sweeps of an AV2 sensor split; the output frame is ``ego``.

    AV2 points come in the ego frame (both lidars merged, origin on the ground at the rear axle).
    The models were trained in a nuScenes LIDAR_TOP frame (1.84 m up, x to the ego's right), so
    the points are moved into a virtual sensor with the nuScenes LIDAR_TOP-to-ego pose and the
    boxes back to the ego frame with it. Intensity as stored, time lag 0 (one sweep).
    """

    frame = Frame.EGO

    def __init__(self, root: str | Path, split: str, taxonomy: Taxonomy | str = "nuscenes-lt3d"):
        from lt3d.data.av2 import AV2Dataset

        self.ds = AV2Dataset(root, split)
        self.taxonomy = load_taxonomy(taxonomy) if isinstance(taxonomy, str) else taxonomy
        self.sample_tokens = [f"{log}:{ts}" for log in self.ds.logs for ts in self.ds.lidar_timestamps(log)]
        if not self.sample_tokens:
            raise LT3DError(f"{self.ds.split_dir}: no LiDAR sweeps (sensors/lidar/*.feather) in any log")
        self.sweeps_used = 1

    def __len__(self) -> int:
        return len(self.sample_tokens)

    def load(self, i: int, with_gt: bool = False) -> LidarFrame:
        token = self.sample_tokens[i]
        pts = self.ds.lidar_points(token).copy()
        pose = self.sensor_to_output(i)
        pts[:, :3] = (pts[:, :3] - pose[:3, 3]) @ pose[:3, :3]  # ego -> virtual sensor
        pts[:, 4] = 0.0
        return LidarFrame(token, pts, pose)

    def sensor_to_output(self, i: int) -> np.ndarray:
        from lt3d.data.synth.rig import LIDAR_TO_EGO_R, LIDAR_TO_EGO_T

        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = LIDAR_TO_EGO_R, LIDAR_TO_EGO_T
        return pose


# What a LiDAR detector reads: any of the three sources (one interface: __len__, load, samples...).
LidarSource = NuScenesLidarSource | InfosLidarSource | AV2LidarSource


def open_source(dataset: DatasetSplit, nsweeps: int = 10, taxonomy: Taxonomy | str = "nuscenes-lt3d") -> LidarSource:
    """The LiDAR source of one split of a dataset (nuScenes format, infos or AV2); a nuScenes-format
    source aggregates ``nsweeps`` sweeps per keyframe.
    """
    if dataset.infos is not None:
        return InfosLidarSource(dataset.infos, taxonomy)
    if dataset.av2_root is not None:
        return AV2LidarSource(dataset.av2_root, dataset.split, taxonomy)
    from lt3d.data.nuscenes_version import resolve_version

    root = dataset.root
    return NuScenesLidarSource(root, resolve_version(root, dataset.version), dataset.split, nsweeps, taxonomy)

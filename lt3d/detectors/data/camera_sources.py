"""Camera sources: the images of a split, resized for a camera detector, with their GT.

A camera source is built from a Cameras table (one row per sample x camera, with ``image_path``)
and, for training, the GT Boxes3D of the same samples in the same frame; so real nuScenes, the
synthetic world (``--dataroot``) and mmdet3d infos (``--infos``) share one reader. Items are
images: ``len(source)`` counts (sample, camera) pairs; ``sample_tokens`` lists the samples.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lt3d.data.frames import pose_matrix
from lt3d.detectors.ops.camera_boxes import boxes_to_camera
from lt3d.detectors.types import ATTRIBUTES, CameraFrame
from lt3d.errors import LT3DError, summarise_items
from lt3d.geometry import box_corners
from lt3d.tables.schema import CAM_INTRINSIC_COLS, Frame
from lt3d.tables.table import Table, column_codes, sensor_points
from lt3d.taxonomy import Taxonomy, load_taxonomy

if TYPE_CHECKING:
    from lt3d.data.datasets import DatasetSplit

# GT whose centre is closer to the camera plane than this is not a training target (its
# projection is unstable), m.
MIN_DEPTH_M = 0.5


def read_image(path: Path, image_wh: tuple[int, int]) -> np.ndarray:
    """(H,W,3) uint8 RGB resized to ``image_wh``; one-line error naming the file when it is
    missing or not a readable image.
    """
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise LT3DError(f"{path}: not a readable image")
    h0, w0 = bgr.shape[:2]
    w, h = image_wh
    resized = cv2.resize(bgr, (w, h), interpolation=cv2.INTER_AREA) if (w0, h0) != (w, h) else bgr
    return np.ascontiguousarray(resized[:, :, ::-1])


class CameraSource:
    """The images of some samples.

    Args:
        cameras: Cameras table (``image_path`` column required).
        gt: GT Boxes3D of the same samples and frame (None: detection only).
        taxonomy: the model's taxonomy; GT labels outside it are not targets.
        image_wh: the detector's input size (images are resized to it, intrinsics scaled).
        frame: the output frame of the camera poses (global or ego).
        check_files: fail up front, naming a file, when image files are missing.
    """

    def __init__(
        self,
        cameras: Table,
        gt: Table | None,
        taxonomy: Taxonomy | str,
        image_wh: tuple[int, int],
        frame: Frame = Frame.GLOBAL,
        check_files: bool = True,
        where: str = "dataset",
    ):
        if not len(cameras):
            raise LT3DError(f"{where}: no camera images for the split")
        if not cameras.has("image_path"):
            raise LT3DError(f"{where}: the cameras table has no image_path column")
        self.taxonomy = load_taxonomy(taxonomy) if isinstance(taxonomy, str) else taxonomy
        self.frame = frame
        self.image_wh = (int(image_wh[0]), int(image_wh[1]))
        self.sweeps_used = None  # camera input: no LiDAR sweeps
        tokens = [str(t) for t in cameras.data.column("sample_token").to_pylist()]
        self.sample_tokens = list(dict.fromkeys(tokens))
        self.cameras = [str(c) for c in cameras.data.column("camera").to_pylist()]
        self.paths = [Path(p) for p in cameras.data.column("image_path").to_pylist()]
        sample_index = {t: i for i, t in enumerate(self.sample_tokens)}
        self.image_sample = np.array([sample_index[t] for t in tokens], dtype=np.int64)
        self.size_wh = np.stack([cameras.col("width"), cameras.col("height")], axis=1).astype(np.float64)
        self.intrinsics = np.stack([cameras.col(c).astype(np.float64) for c in CAM_INTRINSIC_COLS], axis=1)
        self.poses = pose_matrix(
            np.stack([cameras.col(c).astype(np.float64) for c in ("tx", "ty", "tz")], axis=1),
            np.stack([cameras.col(c).astype(np.float64) for c in ("qw", "qx", "qy", "qz")], axis=1),
        )
        if check_files:
            missing = [p for p in self.paths if not p.is_file()]
            if missing:
                raise LT3DError(
                    f"{where}: {len(missing)} of {len(self.paths)} camera images of the split are missing "
                    f"(first: {missing[0]})"
                )
        self._gt_rows: list[np.ndarray] = [np.zeros(0, np.int64)] * len(self.sample_tokens)
        self.gt = gt
        if gt is not None:
            self._index_gt(gt)

    def _index_gt(self, gt: Table) -> None:
        sample = column_codes(gt, "sample_token", self.sample_tokens)
        labels = column_codes(gt, "label", self.taxonomy.classes)
        keep = (sample >= 0) & (labels >= 0)
        keep &= sensor_points(gt) != 0  # boxes no sensor saw are not targets (the evaluator drops them too)
        rows = np.flatnonzero(keep)
        order = rows[np.argsort(sample[rows], kind="stable")]
        bounds = np.searchsorted(sample[order], np.arange(len(self.sample_tokens) + 1))
        self._gt_rows = [order[bounds[i] : bounds[i + 1]] for i in range(len(self.sample_tokens))]
        self._labels = labels
        self._center = np.stack([gt.col(c).astype(np.float64) for c in ("x", "y", "z")], axis=1)
        self._lwh = np.stack([gt.col(c).astype(np.float64) for c in ("length", "width", "height")], axis=1)
        self._yaw = gt.col("yaw").astype(np.float64)
        self._vel = np.stack([gt.col("vx").astype(np.float64), gt.col("vy").astype(np.float64)], axis=1)
        attr = gt.data.column("attribute").to_pylist() if gt.has("attribute") else [None] * len(gt)
        self._attr = np.array([ATTRIBUTES.index(a) if a in ATTRIBUTES else -1 for a in attr], dtype=np.int64)

    def __len__(self) -> int:
        return len(self.paths)

    def scaled_intrinsic(self, i: int) -> np.ndarray:
        sx, sy = self.scale(i)
        fx, fy, cx, cy = self.intrinsics[i]
        return np.array([[fx * sx, 0.0, cx * sx], [0.0, fy * sy, cy * sy], [0.0, 0.0, 1.0]])

    def scale(self, i: int) -> tuple[float, float]:
        """(sx, sy): original pixels -> input pixels."""
        return self.image_wh[0] / self.size_wh[i, 0], self.image_wh[1] / self.size_wh[i, 1]

    def _image_gt(self, i: int) -> tuple[np.ndarray, ...]:
        """Camera-frame boxes (M,9), labels, clipped 2D boxes (M,4), attributes of the GT visible in image i."""
        from lt3d.cameras.projection import project_boxes

        rows = self._gt_rows[self.image_sample[i]]
        if self.gt is None or not len(rows):
            return (
                np.zeros((0, 9), np.float32),
                np.zeros(0, np.int64),
                np.zeros((0, 4), np.float32),
                np.zeros(0, np.int64),
            )
        pose = self.poses[i]
        k = self.scaled_intrinsic(i)
        corners = box_corners(self._center[rows], self._lwh[rows], self._yaw[rows])
        boxes2d, visible = project_boxes(
            corners, pose[:3, :3], pose[:3, 3], (k[0, 0], k[1, 1], k[0, 2], k[1, 2]), self.image_wh
        )
        cam_boxes = boxes_to_camera(self._center[rows], self._lwh[rows], self._yaw[rows], self._vel[rows], pose)
        keep = visible & (cam_boxes[:, 2] > MIN_DEPTH_M)
        return (cam_boxes[keep], self._labels[rows][keep], boxes2d[keep].astype(np.float32), self._attr[rows][keep])

    def trainable_gt(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Image i's GT boxes (M,9, camera frame) and labels (no image is read)."""
        boxes, labels, _, _ = self._image_gt(i)
        return boxes, labels

    def load(self, i: int, with_gt: bool = True) -> CameraFrame:
        image = read_image(self.paths[i], self.image_wh)
        token = self.sample_tokens[self.image_sample[i]]
        if not with_gt:
            return CameraFrame(token, self.cameras[i], image, self.scaled_intrinsic(i), self.poses[i])
        boxes, labels, boxes2d, attrs = self._image_gt(i)
        return CameraFrame(
            token, self.cameras[i], image, self.scaled_intrinsic(i), self.poses[i], boxes, labels, boxes2d, attrs
        )


def open_camera_source(
    dataset: DatasetSplit,
    image_wh: tuple[int, int],
    *,
    taxonomy: Taxonomy | str = "nuscenes-lt3d",
    with_gt: bool = True,
) -> CameraSource:
    """The camera source of one split of a nuScenes-format dataroot or an infos file, its images
    resized to ``image_wh``.
    """
    from lt3d.data.datasets import read_dataset_gt

    if dataset.kind == "av2":
        raise LT3DError(
            f"{dataset.root}: the camera detectors read nuScenes-format images (`dataroot` or `infos`); "
            f"AV2 camera input is not supported"
        )
    tables = read_dataset_gt(dataset, taxonomy)
    cameras, frames = tables.cameras, tables.frames
    if cameras is None:
        raise LT3DError(f"{dataset.root}: no camera records (the camera detectors read the images they name)")
    if dataset.infos is None:
        assert frames is not None  # a nuScenes-format dataroot's split always has its frames
        bad = sorted(set(frames.sample_list()) - set(cameras.data.column("sample_token").to_pylist()))
        if bad:
            raise LT3DError(
                f"{dataset.root}: {len(bad)} sample(s) of split '{dataset.split}' have no camera keyframes: "
                f"{summarise_items(bad)}"
            )
    return CameraSource(cameras, tables.gt if with_gt else None, taxonomy, image_wh, where=dataset.where)

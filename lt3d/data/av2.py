"""Argoverse 2 sensor-dataset reader: ``<root>/<split>/<log_id>/`` -> the lt3d tables.

Boxes are in the **ego** frame of each sweep (frame ``ego``), sample tokens are
``"{log_id}:{timestamp_ns}"``; Frames carry the ``city_SE3_egovehicle`` pose of each sweep and
Cameras the camera-to-**ego** pose (``egovehicle_SE3_sensor``), so that projection works in the
tables' frame. LiDAR sweeps are ``sensors/lidar/<timestamp_ns>.feather`` (float16 x, y, z in the
ego frame, already merged from both lidars).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather

from lt3d.data.av2_cuboids import av2_arrow_to_boxes
from lt3d.data.frames import cameras_table, frames_table, pose_matrix
from lt3d.errors import LT3DError
from lt3d.tables.gt_dir import GTDir
from lt3d.tables.schema import Frame
from lt3d.tables.table import Table


def _read(path: Path) -> pa.Table:
    try:
        return feather.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise LT3DError(f"{path}: not a readable feather file ({str(exc).splitlines()[0]})") from None


class AV2Dataset:
    """Logs of one split of an AV2 sensor-dataset root."""

    def __init__(self, root: str | Path, split: str = "val"):
        self.root = Path(root)
        self.split_dir = self.root / split
        if not self.split_dir.is_dir():
            raise LT3DError(f"{self.split_dir}: no such split folder (expected <root>/<split>/<log_id>/)")
        self.logs = sorted(p.name for p in self.split_dir.iterdir() if (p / "annotations.feather").is_file())
        if not self.logs:
            raise LT3DError(f"{self.split_dir}: no log folders with annotations.feather")

    def log_dir(self, log_id: str) -> Path:
        return self.split_dir / log_id

    def lidar_timestamps(self, log_id: str) -> list[int]:
        folder = self.log_dir(log_id) / "sensors" / "lidar"
        return sorted(int(p.stem) for p in folder.glob("*.feather")) if folder.is_dir() else []

    def lidar_points(self, sample_token: str) -> np.ndarray:
        """(N,5) float32 x, y, z (m, ego frame), intensity, laser number of one sweep."""
        log_id, _, ts = sample_token.rpartition(":")
        path = self.log_dir(log_id) / "sensors" / "lidar" / f"{ts}.feather"
        if not path.is_file():
            raise LT3DError(f"{path}: no LiDAR sweep for sample {sample_token}")
        t = _read(path)
        cols = [t.column(c).to_numpy().astype(np.float32) for c in ("x", "y", "z", "intensity", "laser_number")]
        return np.stack(cols, axis=1)

    def gt_tables(self, logs: list[str] | None = None, only_with_lidar: bool = False) -> GTDir:
        """GT (26 AV2 classes, ego frame, ``num_lidar_pts`` = ``num_interior_pts``), Frames, Cameras.

        Args:
            logs: logs to export (default: all of the split).
            only_with_lidar: keep only sweeps whose LiDAR file is present.
        """
        from lt3d.data.av2_map import drivable_area_polygons
        from lt3d.tables.roi import roi_table

        boxes, frames, cameras, polygons = [], [], [], {}
        for log_id in logs or self.logs:
            log = self.log_dir(log_id)
            ann = _read(log / "annotations.feather")
            if only_with_lidar:
                keep = np.isin(ann.column("timestamp_ns").to_numpy(), self.lidar_timestamps(log_id))
                ann = ann.filter(pa.array(keep))
            table = av2_arrow_to_boxes(ann, str(log / "annotations.feather"), log_id=log_id, drop_unknown=True)
            boxes.append(table)
            stamps = np.unique(ann.column("timestamp_ns").to_numpy())
            frames.append(self._frames(log_id, stamps))
            cams = self._cameras(log_id, stamps)
            if cams is not None:
                cameras.append(cams)
            areas = drivable_area_polygons(log)
            if areas:
                polygons[log_id] = areas
        from lt3d.tables.table import Table as T

        gt = T.concat(boxes)
        all_frames = T.concat(frames)
        gt = T(
            gt.data,
            gt.kind,
            gt.frame,
            gt.taxonomy,
            ({"tool": "gt", "av2_root": str(self.root)},),
            tuple(all_frames.col("sample_token").astype(str)),
        )
        return GTDir(
            gt, all_frames, T.concat(cameras) if cameras else None, roi=roi_table(polygons) if polygons else None
        )

    def _frames(self, log_id: str, stamps: np.ndarray) -> Table:
        path = self.log_dir(log_id) / "city_SE3_egovehicle.feather"
        tokens = [f"{log_id}:{int(t)}" for t in stamps]
        if path.is_file():
            poses_tab = _read(path)
            ts = poses_tab.column("timestamp_ns").to_numpy()
            rows = np.searchsorted(ts, stamps)
            rows = np.clip(rows, 0, len(ts) - 1)
            missing = ts[rows] != stamps
            if missing.any():
                raise LT3DError(
                    f"{path}: no pose at {int(missing.sum())} annotated timestamp(s), e.g. {int(stamps[missing][0])}"
                )

            def num(column: str) -> np.ndarray:
                values: np.ndarray = poses_tab.column(column).to_numpy()[rows]
                return values

            poses = pose_matrix(
                np.stack([num("tx_m"), num("ty_m"), num("tz_m")], 1),
                np.stack([num("qw"), num("qx"), num("qy"), num("qz")], 1),
            )
        else:
            poses = np.tile(np.eye(4), (len(stamps), 1, 1))
        return frames_table(tokens, [log_id] * len(stamps), list(stamps // 1000), poses, {"tool": "gt", "log": log_id})

    def _cameras(self, log_id: str, stamps: np.ndarray) -> Table | None:
        calib = self.log_dir(log_id) / "calibration"
        if not (calib / "intrinsics.feather").is_file() or not (calib / "egovehicle_SE3_sensor.feather").is_file():
            return None
        intr = _read(calib / "intrinsics.feather").to_pylist()
        extr = {r["sensor_name"]: r for r in _read(calib / "egovehicle_SE3_sensor.feather").to_pylist()}
        tokens, names, wh, ks, poses = [], [], [], [], []
        for t in stamps:
            for cam in intr:
                e = extr.get(cam["sensor_name"])
                if e is None:
                    continue
                tokens.append(f"{log_id}:{int(t)}")
                names.append(cam["sensor_name"])
                wh.append((cam["width_px"], cam["height_px"]))
                ks.append([[cam["fx_px"], 0, cam["cx_px"]], [0, cam["fy_px"], cam["cy_px"]], [0, 0, 1]])
                poses.append(
                    pose_matrix(
                        np.array([[e["tx_m"], e["ty_m"], e["tz_m"]]]), np.array([[e["qw"], e["qx"], e["qy"], e["qz"]]])
                    )[0]
                )
        return cameras_table(
            tokens,
            names,
            np.asarray(wh),
            np.asarray(ks, dtype=np.float64),
            np.asarray(poses),
            None,
            {"tool": "gt", "log": log_id},
            frame=Frame.EGO,
        )

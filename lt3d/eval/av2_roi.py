"""Argoverse 2's region of interest, as av2 0.3.6 builds and queries it
(``ArgoverseStaticMap.from_map_dir(..., build_raster=True)``, ``compute_objects_in_roi_mask``).

A log's drivable-area polygons are rasterised at 0.1 m on a grid whose origin is the floor of their
smallest x and y (vertices scaled to the grid and rounded to whole cells; filled with the same
polygon routine av2 uses, Pillow's ``ImageDraw.polygon`` with outline and fill 1), then dilated by
5 m: a cell is in the ROI when its precise L2 distance transform to a drivable cell (OpenCV's
``distanceTransform(DIST_L2, DIST_MASK_PRECISE)``, compared in float32) is at most 50 cells. A box
is in the ROI when **any** of its 8 vertices, taken to the city frame by its sweep's
``city_SE3_egovehicle`` pose, falls on an ROI cell (coordinates scaled and truncated to cells as
av2 does; off the grid counts as outside). A polygon test would disagree with av2 for boxes at the
ROI's edge, and hundreds sit there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from lt3d.tables.table import Table

from dataclasses import dataclass

import numpy as np

from lt3d.geometry import quat_to_matrix

RESOLUTION_SCALE = 10.0  # cells a metre (0.1 m cells)
ROI_DILATION_CELLS = 5.0 * RESOLUTION_SCALE
UNIT_VERTICES = np.array(
    [[+1, +1, +1], [+1, -1, +1], [+1, -1, -1], [+1, +1, -1], [-1, +1, +1], [-1, -1, +1], [-1, -1, -1], [-1, +1, -1]],
    dtype=np.float64,
)


@dataclass(frozen=True)
class RoiRaster:
    """A log's ROI cells (``array[row, col]``, row = y) and the grid's offset (city -> cell:
    ``(xy + offset) * RESOLUTION_SCALE``, truncated).
    """

    array: np.ndarray
    offset: np.ndarray

    @classmethod
    def from_polygons(cls, polygons: list[np.ndarray]) -> RoiRaster:
        import math

        import cv2
        from PIL import Image, ImageDraw

        x_min = math.floor(min(float(p[:, 0].min()) for p in polygons))
        y_min = math.floor(min(float(p[:, 1].min()) for p in polygons))
        x_max = math.ceil(max(float(p[:, 0].max()) for p in polygons))
        y_max = math.ceil(max(float(p[:, 1].max()) for p in polygons))
        height = int((y_max - y_min + 1) * RESOLUTION_SCALE)
        width = int((x_max - x_min + 1) * RESOLUTION_SCALE)
        offset = np.array([-x_min, -y_min], dtype=np.float64)
        image = Image.new("L", size=(width, height), color=0)
        for polygon in polygons:
            cells = np.round(_to_grid(polygon, offset)).astype(np.int32)
            ImageDraw.Draw(image).polygon([(int(x), int(y)) for x, y in cells], outline=1, fill=1)
        drivable = np.array(image)
        distance = cv2.distanceTransform(
            np.ones_like(drivable, dtype=np.uint8) - drivable, distanceType=cv2.DIST_L2, maskSize=cv2.DIST_MASK_PRECISE
        )
        roi = np.less_equal(distance.astype(np.float32), ROI_DILATION_CELLS).astype(np.uint8)
        return cls(roi, offset)

    def contains(self, xy_city: np.ndarray) -> np.ndarray:
        """(N,) bool: the cell under each city (x, y) is in the ROI (off the grid: no)."""
        cells = _to_grid(xy_city, self.offset).astype(np.int64)
        rows, cols = cells[:, 1], cells[:, 0]
        inside = (rows >= 0) & (rows < self.array.shape[0]) & (cols >= 0) & (cols < self.array.shape[1])
        out = np.zeros(len(xy_city), dtype=bool)
        out[inside] = self.array[rows[inside], cols[inside]] == 1
        return out


def _to_grid(xy: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """av2's Sim(2) city -> grid with R = I: ``(xy @ I.T + t) * s``, in that order."""
    result: np.ndarray = (xy @ np.eye(2).T + offset) * RESOLUTION_SCALE
    return result


def box_vertices_city(
    xyz: np.ndarray, lwh: np.ndarray, quat_wxyz: np.ndarray, ego_xyz: np.ndarray, ego_quat_wxyz: np.ndarray
) -> np.ndarray:
    """(N, 8, 3) vertices of ego-frame boxes in the city frame (the ego pose composed with the
    box's pose, as av2's ``CuboidList.transform`` does, then the scaled unit vertices).
    """
    n = len(xyz)
    box = np.tile(np.eye(4), (n, 1, 1))
    box[:, :3, :3] = quat_to_matrix(quat_wxyz)
    box[:, :3, 3] = xyz
    ego = np.tile(np.eye(4), (n, 1, 1))
    ego[:, :3, :3] = quat_to_matrix(ego_quat_wxyz)
    ego[:, :3, 3] = ego_xyz
    city = ego @ box
    local = (lwh[:, None, :] / 2.0) * UNIT_VERTICES[None]
    result: np.ndarray = local @ np.transpose(city[:, :3, :3], (0, 2, 1)) + city[:, None, :3, 3]
    return result


def roi_mask(boxes: Table, frames: Table, rasters: dict[str, RoiRaster]) -> np.ndarray:
    """(N,) bool over a Boxes3D table (ego frame, AV2 sample tokens ``log:timestamp``): the box is
    in its log's ROI. A log without a raster keeps its boxes (as av2 cannot prune without a map).
    """
    from lt3d.tables.table import column_codes, table_quaternions

    n = len(boxes)
    if n == 0:
        return np.zeros(0, dtype=bool)
    rows = column_codes(boxes, "sample_token", np.asarray(frames.col("sample_token")).astype(str).tolist())
    known = rows >= 0  # a sample the frames lack is the evaluator's error to name, after this
    rows = np.where(known, rows, 0)
    ego_xyz = np.stack([frames.col(c).astype(np.float64) for c in ("ego_x", "ego_y", "ego_z")], axis=1)[rows]
    ego_q = np.stack([frames.col(c).astype(np.float64) for c in ("ego_qw", "ego_qx", "ego_qy", "ego_qz")], axis=1)[rows]
    xyz = np.stack([boxes.col(c).astype(np.float64) for c in ("x", "y", "z")], axis=1)
    lwh = np.stack([boxes.col(c).astype(np.float64) for c in ("length", "width", "height")], axis=1)
    vertices = box_vertices_city(xyz, lwh, table_quaternions(boxes), ego_xyz, ego_q)
    logs = np.asarray(frames.col("scene")).astype(str)[rows]
    out = np.ones(n, dtype=bool)
    for log in np.unique(logs[known]):
        raster = rasters.get(log)
        if raster is None:
            continue
        mine = np.flatnonzero((logs == log) & known)
        inside = raster.contains(vertices[mine, :, :2].reshape(-1, 2)).reshape(-1, 8)
        out[mine] = inside.any(axis=1)
    return out

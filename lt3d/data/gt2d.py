"""2D ground truth: the GT 3D boxes projected into each camera of their sample.

One row per (box, camera) in which the box is visible: GT boxes that no sensor saw (0 LiDAR and 0
radar points, where the GT says) are left out, as the 3D evaluator drops them. Each row holds the
image-clipped axis-aligned box of the
projected cuboid (``lt3d.cameras.projection``, the projection the rescore stage uses), its
``truncation`` (1 - clipped area / area of the whole projected extent; 0 = fully inside the
image) and ``depth_m`` (the box centre's depth along the optical axis). ``visibility`` and
``instance`` are carried over from the 3D GT when it has them.
"""

from __future__ import annotations

import numpy as np

from lt3d.cameras.projection import DEFAULT_NEAR_M
from lt3d.cameras.rig import CameraRig, box_arrays, project_into_sample_cameras
from lt3d.tables.schema import BOX2D_COLS, TableKind
from lt3d.tables.table import Table, column_codes, sensor_points, table_from_columns

CARRIED_COLUMNS = ("visibility", "instance", "annotation")


def project_gt_2d(gt: Table, cameras: Table, near_m: float = DEFAULT_NEAR_M) -> Table:
    """Boxes2D ground truth (no ``score``) of a Boxes3D GT table in the cameras' frame.

    Args:
        gt: Boxes3D GT in the frame of ``cameras``' poses (global for nuScenes, ego for AV2).
        cameras: the Cameras table of the same samples.
        near_m: near-plane distance for boxes partly behind a camera, m.
    """
    rig = CameraRig.from_table(cameras)
    sample = column_codes(gt, "sample_token", rig.samples)
    sample = np.where(sensor_points(gt) == 0, -1, sample)  # -1: projected into no camera
    center, lwh, quat = box_arrays(gt)
    box_index, cam_row, boxes, truncation, depth = project_into_sample_cameras(center, lwh, quat, sample, rig, near_m)
    # Rows by image (sample, camera) then GT order: what eval2d and the 2D targets read.
    order = np.lexsort((box_index, cam_row))
    box_index, cam_row = box_index[order], cam_row[order]
    keys = np.asarray(rig.keys, dtype=object)[cam_row]
    cols = {
        "sample_token": np.asarray([k.split("|", 1)[0] for k in keys], dtype=object),
        "camera": np.asarray(rig.cameras, dtype=object)[cam_row],
        "label": gt.data.column("label").take(box_index),
        **{c: boxes[order, i] for i, c in enumerate(BOX2D_COLS)},
        "truncation": truncation[order].astype(np.float32),
        "depth_m": depth[order].astype(np.float32),
    }
    for name in CARRIED_COLUMNS:
        if gt.has(name):
            cols[name] = gt.data.column(name).take(box_index)
    return table_from_columns(
        cols,
        TableKind.BOXES2D,
        taxonomy=gt.taxonomy,
        samples=gt.samples,
        provenance=(*gt.provenance, {"stage": "project-gt-3d-to-2d", "near_m": near_m}),
    )

"""The nuScenes-like sensor rig of the synthetic world (and of the table-level simulation)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

LIDAR_TO_EGO_T = np.array([0.943713, 0.0, 1.84023])
# LIDAR_TOP axes as in nuScenes: lidar x = ego -y, lidar y = ego x (a -90 deg yaw).
LIDAR_TO_EGO_R = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
# name, optical-axis yaw w.r.t. the ego heading (deg), focal length (px at 1600 x 900), position in the ego frame.
CAMERAS = (
    ("CAM_FRONT", 0.0, 1266.4, (1.70, 0.02, 1.51)),
    ("CAM_FRONT_RIGHT", -55.0, 1260.5, (1.55, -0.49, 1.50)),
    ("CAM_FRONT_LEFT", 55.0, 1257.9, (1.52, 0.49, 1.51)),
    ("CAM_BACK", 180.0, 809.2, (0.03, 0.01, 1.59)),
    ("CAM_BACK_LEFT", 110.0, 1256.7, (1.04, 0.48, 1.56)),
    ("CAM_BACK_RIGHT", -110.0, 1259.5, (1.05, -0.48, 1.56)),
)
IMAGE_WH = (1600, 900)


def cam_to_ego(yaw_deg: float, position: Sequence[float] | np.ndarray) -> np.ndarray:
    """(4,4) camera-to-ego pose of a level OpenCV camera (x right, y down, z forward) whose optical
    axis points ``yaw_deg`` from the ego heading (ego: x forward, y left, z up).
    """
    yaw = np.deg2rad(yaw_deg)
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, np.array([0.0, 0.0, -1.0]), fwd], axis=1)
    pose[:3, 3] = position
    return pose

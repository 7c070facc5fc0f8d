"""nuScenes attributes of LiDAR detections from their class and predicted speed.

The LiDAR detectors have no attribute head; like the nuScenes CenterPoint / mmdet3d result
writers, they name each box's attribute from its class and predicted BEV speed, so that the
nuScenes AAE is a real figure rather than 1.0 for every box. Moving above
``MOVING_SPEED_MPS`` (mmdet3d's 0.2 m/s): vehicles ``vehicle.moving``, two-wheelers
``cycle.with_rider``, people ``pedestrian.moving``; below it: ``vehicle.parked`` (a bus
``vehicle.stopped``, as mmdet3d writes it), ``cycle.without_rider``, ``pedestrian.standing``.
Classes without nuScenes attributes (cones, barriers, debris, strollers, ...) get ``""``.
"""

from __future__ import annotations

import numpy as np

MOVING_SPEED_MPS = 0.2
# Class names of the nuScenes and nuScenes-LT3D taxonomies by the attribute family they carry.
VEHICLES = frozenset({"car", "truck", "trailer", "bus", "construction_vehicle", "emergency_vehicle"})
CYCLES = frozenset({"bicycle", "motorcycle"})
PEOPLE = frozenset({"pedestrian", "adult", "child", "police_officer", "construction_worker"})
_TAXONOMIES_WITH_ATTRIBUTES = ("nuscenes", "nuscenes-lt3d")


def speed_attributes(labels: np.ndarray, vx_mps: np.ndarray, vy_mps: np.ndarray, taxonomy: str) -> np.ndarray | None:
    """(N,) object array of attribute names for boxes of ``labels`` with BEV velocity (vx, vy) in
    m/s (NaN: unknown, read as not moving); None for a taxonomy without nuScenes attributes (AV2).
    """
    if taxonomy not in _TAXONOMIES_WITH_ATTRIBUTES:
        return None
    labels = np.asarray(labels, dtype=object)
    speed = np.hypot(np.asarray(vx_mps, dtype=np.float64), np.asarray(vy_mps, dtype=np.float64))
    moving = np.nan_to_num(speed, nan=0.0) > MOVING_SPEED_MPS
    out = np.full(len(labels), "", dtype=object)
    for family, when_moving, when_still in (
        (VEHICLES, "vehicle.moving", "vehicle.parked"),
        (CYCLES, "cycle.with_rider", "cycle.without_rider"),
        (PEOPLE, "pedestrian.moving", "pedestrian.standing"),
    ):
        member = np.isin(labels, list(family))
        out[member & moving] = when_moving
        out[member & ~moving] = when_still
    out[(labels == "bus") & ~moving] = "vehicle.stopped"
    return out

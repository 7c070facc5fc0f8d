"""Scenes of the synthetic world: a straight road, the ego driving along it, and long-tailed
object instances placed by class (lanes, parking, bike lanes, sidewalks, work zones) moving on
straight lines at per-class speeds. All positions are analytic in time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lt3d.data.synth.appearance import SUPERCLASS_LOOK, class_look
from lt3d.data.synth.config import BIKE_RACK, CLASS_SPECS, EXTRA_SPECS, SynthConfig
from lt3d.taxonomy import load_taxonomy

LANES_Y = (-5.25, 1.75, 5.25)  # the ego drives in y = -1.75
EGO_LANE_Y = -1.75
ANNOTATION_RANGE_M = 80.0


@dataclass
class Instance:
    """One object: class, raw category (None: not annotated), size, motion, look."""

    cls: str
    category: str | None
    lwh: np.ndarray
    p0: np.ndarray  # scene-frame centre at t = 0
    yaw: float  # scene-frame heading
    speed: float
    attribute: str  # "" for none
    look: dict[str, Any]
    reflectivity: float

    def position(self, t: float) -> np.ndarray:
        result: np.ndarray = self.p0 + self.speed * t * np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])
        return result


@dataclass
class Scene:
    name: str
    index: int
    origin: np.ndarray  # global position of the scene frame
    theta: float  # global rotation of the scene frame
    ego_speed: float
    instances: list[Instance]

    def to_global(self, p_scene: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.theta), np.sin(self.theta)
        p = np.asarray(p_scene, dtype=np.float64)
        return np.stack(
            [self.origin[0] + c * p[..., 0] - s * p[..., 1], self.origin[1] + s * p[..., 0] + c * p[..., 1], p[..., 2]],
            axis=-1,
        )

    def ego(self, t: float) -> tuple[np.ndarray, float]:
        """Global ego position (rear axle on the ground) and heading at time t."""
        return self.to_global(np.array([self.ego_speed * t, EGO_LANE_Y, 0.0])), self.theta


def _attribute(cls: str, moving: bool, rng: np.random.Generator) -> str:
    parent = load_taxonomy("nuscenes-lt3d").parent.get(cls)
    if cls in ("bicycle", "motorcycle"):
        return "cycle.with_rider" if moving or rng.random() < 0.2 else "cycle.without_rider"
    if parent == "vehicle":
        return "vehicle.moving" if moving else ("vehicle.parked" if rng.random() < 0.8 else "vehicle.stopped")
    if parent == "pedestrian" and cls not in ("stroller", "personal_mobility"):
        if moving:
            return "pedestrian.moving"
        return "pedestrian.sitting_lying_down" if rng.random() < 0.05 else "pedestrian.standing"
    if cls == "wheelchair":
        return "pedestrian.moving" if moving else "pedestrian.standing"
    return ""


REFLECTIVITY = {
    "traffic_cone": 90.0,
    "barrier": 60.0,
    "emergency_vehicle": 55.0,
    "police_officer": 45.0,
    "construction_worker": 70.0,
}


def _place(
    zone: str,
    cls: str,
    lwh: np.ndarray,
    moving: bool,
    x_range: tuple[float, float],
    work_zone: tuple[float, float] | None,
    rng: np.random.Generator,
) -> tuple[np.ndarray, float]:
    x = rng.uniform(*x_range)
    side = 1.0 if rng.random() < 0.5 else -1.0
    if zone == "lane" and (moving or rng.random() < 0.4):
        y = float(rng.choice(LANES_Y))
        yaw = 0.0 if y < 0 else np.pi
    elif zone in ("lane", "parked"):
        y = side * (8.0 + lwh[1] / 2)
        yaw = 0.0 if side < 0 else np.pi
    elif zone == "edge":
        y = side * 7.0 if moving else side * (9.6 + rng.uniform(0, 1.5))
        yaw = (0.0 if side < 0 else np.pi) if moving else rng.uniform(-np.pi, np.pi)
    elif zone == "sidewalk":
        y = side * rng.uniform(10.0, 14.0)
        yaw = (0.0 if rng.random() < 0.5 else np.pi) + rng.normal(0, 0.1) if moving else rng.uniform(-np.pi, np.pi)
    elif zone == "road":
        y = rng.uniform(-7.0, 7.0)
        yaw = rng.uniform(-np.pi, np.pi)
    elif zone == "work":
        if work_zone is None:
            y = side * rng.uniform(7.5, 9.0)
        else:
            x = rng.uniform(work_zone[0], work_zone[0] + 35.0)
            y = work_zone[1] * rng.uniform(4.8, 7.6)
        yaw = (
            rng.choice([0.0, np.pi / 2, np.pi]) + rng.normal(0, 0.05)
            if cls == "barrier"
            else rng.uniform(-np.pi, np.pi)
        )
    else:
        raise NotImplementedError(zone)
    return np.array([x, y, lwh[2] / 2]), float(yaw)


def _overlaps(p: np.ndarray, lwh: np.ndarray, placed: list[tuple[np.ndarray, float]]) -> bool:
    r = 0.5 * float(np.hypot(lwh[0], lwh[1]))
    return any(np.hypot(*(p[:2] - q[:2])) < r + rq for q, rq in placed)


def make_scene(cfg: SynthConfig, index: int, name: str) -> Scene:
    """Draw one scene deterministically from (seed, index); the writer passes the number of the
    scene's name as ``index`` (``writer.scene_number``), so a scene's content follows its name.
    """
    rng = np.random.default_rng([cfg.seed, index])
    duration = cfg.samples_per_scene * 0.5
    ego_speed = rng.uniform(2.0, 9.0)
    x_range = (-55.0, ego_speed * duration + 55.0)
    specs = {**CLASS_SPECS, **EXTRA_SPECS}
    names = list(specs)
    freq = np.array([specs[n][5] for n in names], dtype=np.float64) ** cfg.tail_boost
    n_objects = rng.poisson(cfg.objects_per_scene)
    work_zone = (rng.uniform(*x_range), 1.0 if rng.random() < 0.5 else -1.0) if rng.random() < 0.7 else None
    tax = load_taxonomy("nuscenes-lt3d")
    instances: list[Instance] = []
    placed: list[tuple[np.ndarray, float]] = []
    for cls in rng.choice(names, n_objects, p=freq / freq.sum()):
        category, mean_lwh, zone, speeds, p_move, _ = specs[cls]
        lwh = np.asarray(mean_lwh) * rng.uniform(0.9, 1.1, 3)
        moving = rng.random() < p_move
        for _ in range(10):
            p0, yaw = _place(zone, cls, lwh, moving, x_range, work_zone, rng)
            if moving or not _overlaps(p0, lwh, placed):
                break
        else:
            continue
        if not moving:
            placed.append((p0, 0.5 * float(np.hypot(lwh[0], lwh[1]))))
        speed = rng.uniform(*speeds) if moving else 0.0
        parent = tax.parent.get(cls, "pedestrian" if cls == "wheelchair" else "movable")
        look = class_look(cls, SUPERCLASS_LOOK.get(parent), cfg.appearance_similarity, rng)
        instances.append(
            Instance(
                cls, category, lwh, p0, yaw, speed, _attribute(cls, moving, rng), look, REFLECTIVITY.get(cls, 30.0)
            )
        )
    # Bicycle racks with parked bicycles inside (for the evaluator's bike-rack filter).
    for _ in range(rng.poisson(0.6)):
        side = 1.0 if rng.random() < 0.5 else -1.0
        lwh = np.asarray(BIKE_RACK[1])
        p0 = np.array([rng.uniform(*x_range), side * 10.2, lwh[2] / 2])
        if _overlaps(p0, lwh, placed):
            continue
        placed.append((p0, 0.5 * float(np.hypot(lwh[0], lwh[1]))))
        instances.append(
            Instance(
                "bicycle_rack", BIKE_RACK[0], lwh, p0, 0.0, 0.0, "", class_look("bicycle_rack", None, 0, rng), 20.0
            )
        )
        for k in range(int(rng.integers(1, 4))):
            bike = np.asarray(CLASS_SPECS["bicycle"][1]) * rng.uniform(0.95, 1.05, 3)
            pb = p0 + np.array([-1.0 + k * 0.9, 0.0, bike[2] / 2 - lwh[2] / 2])
            instances.append(
                Instance(
                    "bicycle",
                    CLASS_SPECS["bicycle"][0],
                    bike,
                    pb,
                    np.pi / 2,
                    0.0,
                    "cycle.without_rider",
                    class_look("bicycle", None, 0, rng),
                    30.0,
                )
            )
    # Unannotated clutter: poles and bins behind the sidewalks.
    for _ in range(cfg.clutter):
        side = 1.0 if rng.random() < 0.5 else -1.0
        lwh = np.array([0.3, 0.3, 4.0]) if rng.random() < 0.6 else np.array([1.2, 0.8, 1.3])
        p0 = np.array([rng.uniform(*x_range), side * rng.uniform(15.0, 22.0), lwh[2] / 2])
        instances.append(
            Instance(
                "clutter", None, lwh, p0, rng.uniform(-np.pi, np.pi), 0.0, "", class_look("clutter", None, 0, rng), 25.0
            )
        )
    # Scenes 3 km apart on a 10 x 10 grid (global coordinates stay within ~30 km, as float32
    # consumers of global positions expect); scenes 100 numbers apart share a place, as logs of
    # one city do.
    origin = np.array([400.0 + 3000.0 * (index % 10), 900.0 + 3000.0 * ((index // 10) % 10), 0.0])
    return Scene(
        name=name,
        index=index,
        origin=origin,
        theta=float(rng.uniform(-np.pi, np.pi)),
        ego_speed=ego_speed,
        instances=instances,
    )

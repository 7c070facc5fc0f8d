"""Configuration of the synthetic world, and its classes as data."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

# LT3D class -> (raw nuScenes category, mean (l, w, h) m, zone, (min, max) speed m/s when moving,
#                probability of moving, relative frequency ~ nuScenes train counts in thousands).
CLASS_SPECS: dict[str, tuple[Any, ...]] = {
    "car": ("vehicle.car", (4.63, 1.96, 1.74), "lane", (3.0, 12.0), 0.6, 400),
    "truck": ("vehicle.truck", (6.93, 2.51, 2.84), "lane", (2.0, 10.0), 0.5, 70),
    "trailer": ("vehicle.trailer", (12.0, 2.90, 3.87), "parked", (2.0, 8.0), 0.2, 20),
    "bus": ("vehicle.bus.rigid", (11.0, 2.95, 3.47), "lane", (2.0, 10.0), 0.6, 13),
    "construction_vehicle": ("vehicle.construction", (6.37, 2.85, 3.19), "work", (0.5, 3.0), 0.2, 12),
    "bicycle": ("vehicle.bicycle", (1.70, 0.60, 1.28), "edge", (2.0, 6.0), 0.4, 9),
    "motorcycle": ("vehicle.motorcycle", (2.11, 0.77, 1.47), "edge", (3.0, 12.0), 0.5, 10),
    "emergency_vehicle": ("vehicle.emergency.police", (5.20, 2.10, 1.95), "lane", (3.0, 14.0), 0.5, 2),
    "adult": ("human.pedestrian.adult", (0.73, 0.67, 1.77), "sidewalk", (0.5, 1.6), 0.7, 160),
    "child": ("human.pedestrian.child", (0.50, 0.48, 1.22), "sidewalk", (0.5, 1.5), 0.7, 1.6),
    "police_officer": ("human.pedestrian.police_officer", (0.73, 0.70, 1.80), "edge", (0.3, 1.2), 0.3, 1.1),
    "construction_worker": ("human.pedestrian.construction_worker", (0.75, 0.70, 1.77), "work", (0.3, 1.0), 0.3, 9),
    "stroller": ("human.pedestrian.stroller", (0.95, 0.60, 1.12), "sidewalk", (0.5, 1.3), 0.7, 1.0),
    "personal_mobility": ("human.pedestrian.personal_mobility", (1.20, 0.62, 1.40), "sidewalk", (1.0, 4.0), 0.8, 0.7),
    "pushable_pullable": ("movable_object.pushable_pullable", (0.80, 0.62, 1.10), "sidewalk", (0.0, 0.0), 0.0, 24),
    "debris": ("movable_object.debris", (0.90, 0.80, 0.35), "road", (0.0, 0.0), 0.0, 3),
    "traffic_cone": ("movable_object.trafficcone", (0.41, 0.41, 1.07), "work", (0.0, 0.0), 0.0, 80),
    "barrier": ("movable_object.barrier", (2.50, 0.50, 0.98), "work", (0.0, 0.0), 0.0, 120),
}
# Raw categories the LT3D taxonomy drops, generated rarely so that the mapping is exercised.
EXTRA_SPECS: dict[str, tuple[Any, ...]] = {
    "wheelchair": ("human.pedestrian.wheelchair", (1.10, 0.70, 1.30), "sidewalk", (0.3, 1.0), 0.5, 0.4),
    "animal": ("animal", (0.80, 0.35, 0.60), "sidewalk", (0.3, 2.0), 0.5, 0.4),
}
BIKE_RACK = ("static_object.bicycle_rack", (3.0, 1.2, 1.2))
NUSCENES_CATEGORIES = (
    "animal",
    "human.pedestrian.adult",
    "human.pedestrian.child",
    "human.pedestrian.construction_worker",
    "human.pedestrian.personal_mobility",
    "human.pedestrian.police_officer",
    "human.pedestrian.stroller",
    "human.pedestrian.wheelchair",
    "movable_object.barrier",
    "movable_object.debris",
    "movable_object.pushable_pullable",
    "movable_object.trafficcone",
    "static_object.bicycle_rack",
    "vehicle.bicycle",
    "vehicle.bus.bendy",
    "vehicle.bus.rigid",
    "vehicle.car",
    "vehicle.construction",
    "vehicle.emergency.ambulance",
    "vehicle.emergency.police",
    "vehicle.motorcycle",
    "vehicle.trailer",
    "vehicle.truck",
)
ATTRIBUTES = (
    "vehicle.moving",
    "vehicle.stopped",
    "vehicle.parked",
    "cycle.with_rider",
    "cycle.without_rider",
    "pedestrian.sitting_lying_down",
    "pedestrian.standing",
    "pedestrian.moving",
)
VISIBILITY_LEVELS = (
    ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
)


@dataclass(frozen=True)
class SynthConfig:
    """Size and difficulty of the synthetic world.

    Attributes:
        scenes: number of scenes (10 with the official mini scene names -> version v1.0-mini;
            more -> official trainval scene names, version v1.0-trainval).
        samples_per_scene: keyframes (2 Hz) per scene.
        seed: everything is deterministic given the seed.
        sweeps: LiDAR sweeps per keyframe written (the keyframe plus sweeps-1 previous 20 Hz sweeps).
        image_scale: camera image size factor (1.0 = 1600 x 900; intrinsics scale with it).
        objects_per_scene: mean number of object instances per scene.
        beams: LiDAR beams (32 like nuScenes' HDL-32E), elevations -30.67 .. +10.67 deg.
        azimuth_steps: LiDAR azimuth samples per revolution.
        range_noise_m: sigma of the LiDAR range noise.
        dropout: fraction of LiDAR returns dropped.
        appearance_similarity: 0 = sibling classes look distinct in images, 1 = identical.
        clutter: extra static background boxes (poles, bins) per scene, unannotated.
        tail_boost: exponent < 1 flattens the class frequencies (1.0 = nuScenes-like imbalance).
        val_fraction: fraction of scenes in the val split (used when ``splits`` is None).
        test_fraction: fraction of scenes in the test split (used when ``splits`` is None).
        splits: (train, val, test) scene counts summing to ``scenes``; None: from the fractions.
        test_samples_per_scene: keyframes of each **test** scene (None: ``samples_per_scene``).
            Test scenes need generation and detection but no training, so a split sized for the
            tail can have many short scenes cheaply.
        test_tail_boost: ``tail_boost`` of the test scenes (None: ``tail_boost``): rare classes
            drawn more often where they are scored, so that a Few group rests on several objects.
        workers: processes generating scenes.
        tables_only: write the nuScenes tables only, no sensor files (scale benchmarks): no ray is
            cast, ``num_lidar_pts`` is estimated from each box's angular extent (no occlusion, so
            every box is fully visible), and ``sweeps`` is ignored (one LiDAR sample_data per sample).
    """

    scenes: int = 10
    samples_per_scene: int = 20
    seed: int = 0
    sweeps: int = 10
    image_scale: float = 1.0
    objects_per_scene: float = 90.0
    beams: int = 32
    azimuth_steps: int = 1080
    range_noise_m: float = 0.02
    dropout: float = 0.05
    appearance_similarity: float = 0.0
    clutter: int = 20
    tail_boost: float = 1.0
    val_fraction: float = 0.2
    test_fraction: float = 0.2
    splits: tuple[int, int, int] | None = None
    test_samples_per_scene: int | None = None
    test_tail_boost: float | None = None
    workers: int = 1
    tables_only: bool = False

    def for_split(self, split: str) -> SynthConfig:
        """The settings a scene of ``split`` is drawn with (the test overrides applied to test)."""
        if split != "test" or (self.test_samples_per_scene is None and self.test_tail_boost is None):
            return self
        from dataclasses import replace

        return replace(
            self,
            samples_per_scene=self.test_samples_per_scene or self.samples_per_scene,
            tail_boost=self.tail_boost if self.test_tail_boost is None else self.test_tail_boost,
            test_samples_per_scene=None,
            test_tail_boost=None,
        )

    @property
    def version(self) -> str:
        return "v1.0-mini" if self.scenes <= 10 else "v1.0-trainval"

    def split_sizes(self) -> tuple[int, int, int]:
        """(train, val, test) scene counts: ``splits`` as given, else from the fractions (at
        least one val scene from 2 scenes on and one test scene from 3 on, when the fraction is > 0).
        """
        if self.splits is not None:
            n_train, n_val, n_test = (int(n) for n in self.splits)
            return n_train, n_val, n_test
        n = self.scenes
        n_val = max(1, round(n * self.val_fraction)) if n >= 2 and self.val_fraction > 0 else 0
        n_test = max(1, round(n * self.test_fraction)) if n >= 3 and self.test_fraction > 0 else 0
        n_train = n - n_val - n_test
        if n_train < 1:
            raise ValueError(f"{n} scenes leave no train scene at val {self.val_fraction}, test {self.test_fraction}")
        return n_train, n_val, n_test

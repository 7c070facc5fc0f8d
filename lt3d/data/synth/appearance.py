"""Class appearance for the synthetic cameras: a body colour, bands on the side faces, a top colour.

Siblings share geometry but not looks (police officer vs construction worker vs adult), which is
what makes the tail easy from RGB and hard from LiDAR; ``appearance_similarity`` blends every
class towards its superclass's mean look to make images harder too.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

# BGR colours. Bands: (bottom fraction, top fraction, colour) on the side faces.
APPEARANCE: dict[str, dict[str, Any]] = {
    "car": {"body": None, "bands": [(0.45, 0.75, (60, 60, 60))]},  # random paint, dark windows
    "truck": {"body": (225, 225, 225), "bands": [(0.6, 0.9, (80, 80, 80))]},
    "trailer": {"body": (180, 190, 200), "bands": [(0.05, 0.12, (40, 40, 200))]},
    "bus": {"body": (40, 170, 240), "bands": [(0.45, 0.8, (50, 50, 50))]},
    "construction_vehicle": {"body": (20, 200, 240), "bands": [(0.5, 0.9, (40, 40, 40))]},
    "bicycle": {"body": (40, 40, 40), "bands": [(0.0, 0.4, (20, 20, 20)), (0.6, 1.0, (120, 60, 200))]},
    "motorcycle": {"body": (30, 30, 160), "bands": [(0.0, 0.35, (25, 25, 25))]},
    "emergency_vehicle": {"body": (245, 245, 245), "bands": [(0.3, 0.45, (30, 30, 220)), (0.9, 1.0, (230, 80, 20))]},
    "adult": {"body": None, "bands": [(0.0, 0.5, (90, 60, 40)), (0.88, 1.0, (120, 160, 200))]},
    "child": {"body": (60, 200, 255), "bands": [(0.0, 0.45, (200, 80, 200)), (0.85, 1.0, (120, 160, 200))]},
    "police_officer": {"body": (90, 40, 20), "bands": [(0.55, 0.65, (255, 255, 255)), (0.88, 1.0, (30, 30, 30))]},
    "construction_worker": {
        "body": (0, 140, 255),
        "bands": [(0.45, 0.52, (230, 230, 230)), (0.65, 0.72, (230, 230, 230)), (0.88, 1.0, (0, 230, 255))],
    },
    "stroller": {"body": (160, 60, 120), "bands": [(0.0, 0.25, (20, 20, 20)), (0.7, 1.0, (200, 120, 170))]},
    "personal_mobility": {"body": (50, 50, 50), "bands": [(0.0, 0.15, (0, 200, 0)), (0.85, 1.0, (120, 160, 200))]},
    "pushable_pullable": {"body": (40, 120, 40), "bands": [(0.85, 1.0, (30, 80, 30))]},
    "debris": {"body": (40, 80, 120), "bands": []},
    "traffic_cone": {"body": (0, 110, 255), "bands": [(0.35, 0.55, (255, 255, 255))]},
    "barrier": {"body": (40, 40, 220), "bands": [(0.2, 0.4, (255, 255, 255)), (0.6, 0.8, (255, 255, 255))]},
    "wheelchair": {"body": (70, 70, 70), "bands": [(0.0, 0.3, (20, 20, 20))]},
    "animal": {"body": (60, 100, 150), "bands": []},
    "bicycle_rack": {"body": (150, 150, 150), "bands": []},
    "clutter": {"body": (110, 120, 110), "bands": []},
}


def class_look(
    name: str, superclass_look: dict[str, Any] | None, similarity: float, rng: np.random.Generator
) -> dict[str, Any]:
    """A concrete look for one instance: random colours where the class has none, then blended."""
    spec = APPEARANCE.get(name, APPEARANCE["clutter"])
    body = spec["body"] if spec["body"] is not None else tuple(int(v) for v in rng.integers(30, 230, 3))
    bands = list(spec["bands"])
    if superclass_look is not None and similarity > 0:

        def mix(a: Sequence[int], b: Sequence[int]) -> tuple[int, ...]:
            return tuple(int(round((1 - similarity) * x + similarity * y)) for x, y in zip(a, b))

        body = mix(body, superclass_look["body"])
        bands = [(lo, hi, mix(c, superclass_look["body"])) for lo, hi, c in bands]
    return {"body": body, "bands": bands}


SUPERCLASS_LOOK = {
    "vehicle": {"body": (150, 150, 150)},
    "pedestrian": {"body": (90, 90, 120)},
    "movable": {"body": (60, 110, 160)},
}

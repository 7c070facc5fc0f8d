"""Post-hoc LiDAR-RGB fusion stages: the KD-tree ``Filter``, the projection/IoU ``Rescore`` and the
calibrated image-plane ``LateFusion``.

Stages are frozen dataclasses; ``Filter(radius_m=2) | Rescore()`` or ``Pipeline([...])`` compose
them, and every stage appends its name and parameters to the output's provenance.

The names below are imported on first use (PEP 562), so that ``from lt3d.fusion import Filter``
loads the filter alone: the projection kernels (numba), late fusion's assignment (scipy.optimize)
and the sweep's evaluator are start-up that the ``filter`` command does not need.
"""

from __future__ import annotations

import importlib
from typing import Any

_MODULE_OF = {
    "Calibration": "lt3d.fusion.calibration",
    "Ensemble": "lt3d.fusion.ensemble",
    "Filter": "lt3d.fusion.filter",
    "LateFusion": "lt3d.fusion.latefusion",
    "Rescore": "lt3d.fusion.rescore",
    "Evidence": "lt3d.fusion.stage",
    "Pipeline": "lt3d.fusion.stage",
    "StageResult": "lt3d.fusion.stage",
    "StageSummary": "lt3d.fusion.stage",
    "SweepResult": "lt3d.fusion.sweep",
    "sweep_radii": "lt3d.fusion.sweep",
}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    if name not in _MODULE_OF:
        raise AttributeError(f"module 'lt3d.fusion' has no attribute '{name}'")
    value = getattr(importlib.import_module(_MODULE_OF[name]), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

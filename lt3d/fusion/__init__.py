"""Post-hoc LiDAR-RGB fusion stages: the KD-tree ``Filter``, the projection/IoU ``Rescore`` and the
calibrated image-plane ``LateFusion``.

Stages are frozen dataclasses; ``Filter(radius_m=2) | Rescore()`` or ``Pipeline([...])`` compose
them, and every stage appends its name and parameters to the output's provenance.
"""

from lt3d.fusion.calibration import Calibration
from lt3d.fusion.filter import Filter
from lt3d.fusion.latefusion import LateFusion
from lt3d.fusion.rescore import Rescore
from lt3d.fusion.stage import Evidence, Pipeline, StageResult, StageSummary
from lt3d.fusion.sweep import SweepResult, sweep_radii

__all__ = ["Calibration", "Evidence", "Filter", "LateFusion", "Pipeline", "Rescore", "StageResult", "StageSummary",
           "SweepResult", "sweep_radii"]

"""Post-hoc LiDAR-RGB fusion stages: the KD-tree ``Filter`` and the projection/IoU ``Rescore``.

Stages are frozen dataclasses; ``Filter(radius_m=2) | Rescore()`` or ``Pipeline([...])`` compose
them, and every stage appends its name and parameters to the output's provenance.
"""

from lt3d.fusion.filter import Filter
from lt3d.fusion.rescore import Rescore
from lt3d.fusion.stage import Evidence, Pipeline, StageResult, StageSummary

__all__ = ["Evidence", "Filter", "Pipeline", "Rescore", "StageResult", "StageSummary"]

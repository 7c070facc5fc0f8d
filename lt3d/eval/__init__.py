"""The bundled LT3D evaluator: nuScenes mAP/NDS with devkit parity, hierarchical AP (LCA 0/1/2),
Many/Medium/Few groups, confusion matrices, per-distance breakdown and the AV2 metric.

Split as the AV2 devkit is: ``inputs`` (checks and filters), ``matching`` (greedy kernels),
``accumulate`` (curves, AP, TP errors), ``metrics`` (per class), ``evaluate`` (orchestration);
``bootstrap`` (scene-bootstrap intervals) and ``compare`` (paired differences) on top.
"""

from lt3d.eval.compare import Comparison, compare
from lt3d.eval.config import PROTOCOLS, EvalConfig, load_config
from lt3d.eval.evaluate import evaluate
from lt3d.eval.report import EvalReport

__all__ = ["PROTOCOLS", "Comparison", "EvalConfig", "EvalReport", "compare", "evaluate", "load_config"]

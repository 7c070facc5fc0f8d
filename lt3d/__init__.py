"""lt3d-fuse: long-tailed 3D detection toolkit.

The common path needs one import::

    import lt3d
    lidar, rgb = lt3d.read_table("cp.parquet"), lt3d.read_table("fcos.parquet")
    gt = lt3d.read_gt("gt_val/")
    pipeline = lt3d.Filter.from_preset("nuscenes-lt3d") | lt3d.Rescore()
    fused = pipeline(lidar, lt3d.Evidence(rgb=rgb, cameras=gt.cameras)).table
    report = lt3d.evaluate(gt.gt, fused, "nuscenes-lt3d", frames=gt.frames)
    report.table("polars")

Detection tables (``lt3d.tables``) are the contract; post-hoc fusion stages live in
``lt3d.fusion``, the LT3D evaluator in ``lt3d.eval``, dataset readers in ``lt3d.data``, format
converters in ``lt3d.convert`` and the PyTorch detectors in ``lt3d.detectors``. The names below
are imported on first use, so ``import lt3d`` costs nothing at a command's start-up and never
imports torch.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from lt3d.errors import LT3DError

__version__ = "0.1.0"

if TYPE_CHECKING:  # what editors and type checkers see; at run time the names load lazily (below)
    from lt3d.convert.formats import read_table as read_table
    from lt3d.convert.formats import write_table as write_table
    from lt3d.eval.compare import compare as compare
    from lt3d.eval.config import load_config as load_config
    from lt3d.eval.evaluate import evaluate as evaluate
    from lt3d.eval.image.evaluate import evaluate_2d as evaluate_2d
    from lt3d.eval.report import read_report as read_report
    from lt3d.fusion.ensemble import Ensemble as Ensemble
    from lt3d.fusion.filter import Filter as Filter
    from lt3d.fusion.latefusion import LateFusion as LateFusion
    from lt3d.fusion.rescore import Rescore as Rescore
    from lt3d.fusion.stage import Evidence as Evidence
    from lt3d.fusion.stage import Pipeline as Pipeline
    from lt3d.fusion.sweep import sweep_radii as sweep_radii
    from lt3d.sim.detectors import example_tables as example_tables
    from lt3d.tables.gt_dir import read_gt_dir as read_gt  # noqa: F401  (in __all__ through _LAZY)
    from lt3d.tables.io import read_parquet as read_parquet
    from lt3d.tables.io import write_parquet as write_parquet
    from lt3d.tables.schema import Frame as Frame
    from lt3d.tables.schema import TableKind as TableKind
    from lt3d.tables.table import Table as Table
    from lt3d.taxonomy import load_taxonomy as load_taxonomy


# name -> defining module, imported on first attribute access (PEP 562).
_LAZY = {
    "Table": "lt3d.tables.table",
    "TableKind": "lt3d.tables.schema",
    "Frame": "lt3d.tables.schema",
    "read_parquet": "lt3d.tables.io",
    "write_parquet": "lt3d.tables.io",
    "read_table": "lt3d.convert.formats",
    "write_table": "lt3d.convert.formats",
    "read_gt": "lt3d.tables.gt_dir",
    "Evidence": "lt3d.fusion.stage",
    "Pipeline": "lt3d.fusion.stage",
    "Filter": "lt3d.fusion.filter",
    "Rescore": "lt3d.fusion.rescore",
    "LateFusion": "lt3d.fusion.latefusion",
    "Ensemble": "lt3d.fusion.ensemble",
    "sweep_radii": "lt3d.fusion.sweep",
    "evaluate": "lt3d.eval.evaluate",
    "evaluate_2d": "lt3d.eval.image.evaluate",
    "compare": "lt3d.eval.compare",
    "read_report": "lt3d.eval.report",
    "load_config": "lt3d.eval.config",
    "load_taxonomy": "lt3d.taxonomy",
    "example_tables": "lt3d.sim.detectors",
}
_RENAMED = {"read_gt": "read_gt_dir"}

__all__ = ["LT3DError", "__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'lt3d' has no attribute {name!r}")
    value = getattr(import_module(module), _RENAMED.get(name, name))
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)

"""The detector registry: a plain dict from name to plug-in class.

Built-in plug-ins are listed by import path (imported on first use, so listing names costs no
torch import); other packages add theirs through the ``lt3d.detectors`` entry-point group, e.g. in
their ``pyproject.toml``::

    [project.entry-points."lt3d.detectors"]
    mydet = "mypkg.mydet:MyDetectorPlugin"

A plug-in class satisfies ``lt3d.detectors.plugin.DetectorPlugin``: ``name``, ``modality``,
``unit``, ``output_kind``, ``config_cls`` (a frozen dataclass), ``presets()``, ``build(config,
taxonomy, class_stats)`` -> the model (``lt3d.detectors.base``), and the engine hooks
(``open_source``, ``training_set``, ``model_inputs``, ``detect``) that subclassing
``LidarPlugin`` or ``CameraPlugin`` provides.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import TYPE_CHECKING

from lt3d.errors import LT3DError

if TYPE_CHECKING:
    from lt3d.detectors.contract import DetectorPlugin

ENTRY_POINT_GROUP = "lt3d.detectors"
BUILTIN: dict[str, str] = {
    "centerpoint": "lt3d.detectors.centerpoint:CenterPointPlugin",
    "pointpillars": "lt3d.detectors.pointpillars:PointPillarsPlugin",
    "fcos3d": "lt3d.detectors.fcos3d:FCOS3DPlugin",
    "centernet2": "lt3d.detectors.centernet2:CenterNet2Plugin",
}


def _paths() -> dict[str, str]:
    paths = dict(BUILTIN)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        paths.setdefault(ep.name, ep.value)
    return paths


def names() -> list[str]:
    """Registered detector names, built-in first."""
    return list(_paths())


def get(name: str) -> type[DetectorPlugin]:
    """The plug-in class registered as ``name``; an unknown name lists the known ones."""
    paths = _paths()
    if name not in paths:
        raise LT3DError(f"unknown detector '{name}'; known: {', '.join(paths)}")
    module, _, attr = paths[name].partition(":")
    try:
        result: type[DetectorPlugin] = getattr(importlib.import_module(module), attr)
        return result
    except (ImportError, AttributeError) as exc:
        raise LT3DError(f"detector '{name}': cannot load {paths[name]} ({exc})") from None

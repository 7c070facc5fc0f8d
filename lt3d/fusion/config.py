"""Stages from text: ``--stage filter:radius=2,classes=child|stroller`` and pipeline TOML files."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError
from lt3d.fusion.calibration import Calibration
from lt3d.fusion.filter import Filter
from lt3d.fusion.latefusion import LateFusion
from lt3d.fusion.rescore import Rescore
from lt3d.fusion.stage import Pipeline
from lt3d.options import load_radius_per_class, parse_class_values

BuiltStage = Filter | Rescore | LateFusion
STAGE_TYPES: dict[str, type[BuiltStage]] = {
    "filter": Filter,
    "rescore": Rescore,
    "latefusion": LateFusion,
}
# Short CLI names -> dataclass fields.
ALIASES = {
    "radius": "radius_m",
    "iou": "iou_threshold",
    "up": "up_factor",
    "down": "down_factor",
    "clip": "clip_scores",
    "agnostic": "class_agnostic",
    "min_score": "min_rgb_score",
    "unmatched": "unmatched_factor",
    "allow_overlap": "allow_calibration_overlap",
    "compatible": "compatible_labels",
    "rescue": "rescue_classes",
}
BOOL_FIELDS = {"class_agnostic", "clip_scores", "use_3d", "allow_calibration_overlap", "clip_probabilities"}
FLOAT_FIELDS = {
    "radius_m",
    "iou_threshold",
    "up_factor",
    "down_factor",
    "min_rgb_score",
    "min_2d_score",
    "near_m",
    "unmatched_factor",
    "min_lidar_score",
    "relaxed_iou",
    "min_ioa_2d",
    "rescue_min_score",
    "rescue_unmatched_factor",
}
NAME_LIST_FIELDS = {"classes", "rescue_classes", "camera_order"}


def _names(text: str) -> tuple[str, ...]:
    return tuple(c for c in text.replace("|", ",").split(",") if c)


def _class_scores(stage_type: str, key: str, value: Any) -> dict[str, float]:
    """``car=0.08|truck=0.06`` (text, as radius_per_class is given) or a TOML table -> {class: score}."""
    if isinstance(value, str):
        return parse_class_values(value, f"stage {stage_type}: {key}")
    if not isinstance(value, dict):
        raise LT3DError(f"stage {stage_type}: {key} must map classes to scores, got {value!r}")
    try:
        return {str(k): float(v) for k, v in value.items()}
    except (TypeError, ValueError):
        raise LT3DError(f"stage {stage_type}: {key} must map classes to numbers, got {value!r}") from None


def _label_pairs(stage_type: str, value: Any) -> tuple[tuple[str, str], ...]:
    """``adult>child|a>b`` (text) or a TOML list of [LiDAR label, 2D label] pairs."""
    if isinstance(value, str):
        value = [item.split(">") for item in _names(value)]
    if not isinstance(value, (list, tuple)) or any(
        not isinstance(p, (list, tuple)) or len(p) != 2 or not all(isinstance(v, str) for v in p) for p in value
    ):
        raise LT3DError(f"stage {stage_type}: compatible_labels are LiDAR>2D label pairs (adult>child), got {value!r}")
    return tuple((a, b) for a, b in value)


def _coerce(stage_type: str, key: str, value: Any) -> Any:
    if key in BOOL_FIELDS and isinstance(value, str):
        if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
            raise LT3DError(f"stage {stage_type}: {key} must be true or false, got '{value}'")
        return value.lower() in ("true", "1", "yes")
    if key == "centre_inside_score" and isinstance(value, str) and value.lower() in ("none", "off", ""):
        return None
    if key in FLOAT_FIELDS or key == "centre_inside_score":
        try:
            return float(value)
        except (TypeError, ValueError):
            raise LT3DError(f"stage {stage_type}: {key} must be a number, got '{value}'") from None
    if key in NAME_LIST_FIELDS and isinstance(value, str):
        return _names(value)
    if key in NAME_LIST_FIELDS and not (isinstance(value, (list, tuple)) and all(isinstance(c, str) for c in value)):
        raise LT3DError(f"stage {stage_type}: {key} must be a list of names, got {value!r}")
    if key == "min_lidar_score_per_class":
        return _class_scores(stage_type, key, value)
    if key == "compatible_labels":
        return _label_pairs(stage_type, value)
    if key in BOOL_FIELDS and not isinstance(value, bool):
        raise LT3DError(f"stage {stage_type}: {key} must be true or false, got {value!r}")
    if key == "preset" and not isinstance(value, str):
        raise LT3DError(f"stage {stage_type}: preset must be a name, got {value!r}")
    if key == "radius_per_class_m":
        return load_radius_per_class(value)
    if key == "calibration" and not isinstance(value, Calibration):
        return Calibration.read(str(value))
    return value


def build_stage(stage_type: str, params: dict[str, Any]) -> BuiltStage:
    if stage_type not in STAGE_TYPES:
        raise LT3DError(f"unknown stage '{stage_type}'; choose one of {', '.join(STAGE_TYPES)}")
    cls = STAGE_TYPES[stage_type]
    params = {ALIASES.get(k, k): v for k, v in params.items()}
    preset = params.pop("preset", None)
    fields = {f.name for f in dataclasses.fields(cls)} - {"name"}
    unknown = sorted(set(params) - fields)
    if unknown:
        raise LT3DError(
            f"stage {stage_type}: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(fields))}"
        )
    params = {k: _coerce(stage_type, k, v) for k, v in params.items()}
    if preset is not None:
        if cls is Filter:
            return Filter.from_preset(str(preset), **params)
        if cls is LateFusion:
            return LateFusion.from_preset(str(preset), **params)
        raise LT3DError(f"stage {stage_type}: presets exist only for the filter and late fusion")
    return cls(**params)


def parse_stage_spec(spec: str) -> BuiltStage:
    """``name[:key=value,key=value]`` -> a stage; list values use ``|`` (classes=child|stroller)."""
    stage_type, _, rest = spec.partition(":")
    params: dict[str, Any] = {}
    for item in rest.split(","):
        if not item.strip():
            continue
        key, sep, value = item.partition("=")
        if not sep:
            raise LT3DError(f"stage spec '{spec}': expected key=value, got '{item}'")
        params[key.strip()] = value.strip()
    return build_stage(stage_type.strip(), params)


def load_pipeline_toml(path: str | Path) -> Pipeline:
    """A TOML file with ``[[stage]]`` tables, each with ``type`` and the stage's parameters."""
    path = Path(path)
    try:
        spec = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise LT3DError(f"{path}: not a readable pipeline TOML ({exc})") from None
    stages = spec.get("stage")
    if not isinstance(stages, list) or not stages:
        raise LT3DError(f"{path}: needs one or more [[stage]] tables")
    built: list[BuiltStage] = []
    for i, entry in enumerate(stages):
        entry = dict(entry)
        stage_type = entry.pop("type", None)
        if stage_type is None:
            raise LT3DError(f"{path}: stage {i + 1} has no 'type'")
        if not isinstance(stage_type, str):
            raise LT3DError(
                f"{path}: stage {i + 1}: 'type' must be a string ({', '.join(STAGE_TYPES)}), got {stage_type!r}"
            )
        try:
            built.append(build_stage(stage_type, entry))
        except LT3DError as exc:
            raise LT3DError(f"{path}: stage {i + 1}: {exc}") from None
    return Pipeline(tuple(built))

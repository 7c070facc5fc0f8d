"""What ``detect`` may change in a trained detector's config: its inference settings.

A checkpoint's config fixes the network and what it was trained on; the fields below only change
how its outputs become boxes, so a run may set them (``lt3d-fuse detect ... --set
score_threshold=0.2 --set nms_iou=0.3``, or a ``--config`` file) without retraining. An override
of any other field is refused: the weights were trained for it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError


def _real(v: Any) -> bool:
    """A number given as a number (a TOML ``true`` is not 1)."""
    return isinstance(v, int | float) and not isinstance(v, bool)


def _unit(v: Any) -> bool:
    return _real(v) and 0 <= v <= 1


def _iou(v: Any) -> bool:
    return _real(v) and 0 < v <= 1


def _count(v: Any) -> bool:
    return _real(v) and isinstance(v, int) and v >= 1


def _sigma(v: Any) -> bool:
    return _real(v) and math.isfinite(v) and v >= 0


def _variant(v: Any) -> bool:
    from lt3d.detectors.hierarchy import INFERENCE_VARIANTS

    return v in INFERENCE_VARIANTS


# field -> (valid, the rule in words). A detector's config has the fields that apply to it.
INFERENCE_FIELDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "score_threshold": (_unit, "in [0, 1]"),
    "inference_variant": (_variant, "one of fine, object, coarse, both"),
    "nms_iou": (_iou, "in (0, 1]"),
    "bev_nms_iou": (_iou, "in (0, 1]"),
    "proposal_nms_iou": (_iou, "in (0, 1]"),
    "max_boxes": (_count, "an integer >= 1"),
    "max_candidates": (_count, "an integer >= 1"),
    "proposals_test": (_count, "an integer >= 1"),
    "test_flip": (lambda v: isinstance(v, bool), "true or false"),
    "soft_nms_sigma": (_sigma, ">= 0"),
    "class_score_weight": (_unit, "in [0, 1]"),
}


def inference_fields(config: Any) -> list[str]:
    """The inference settings ``config``'s detector has."""
    names = {f.name for f in dataclasses.fields(config)}
    return [name for name in INFERENCE_FIELDS if name in names]


def check_inference_setting(config: Any, name: str, value: Any, detector: str = "") -> None:
    """Raise ``LT3DError`` unless ``name`` is an inference setting of ``config`` and ``value`` fits."""
    if name not in inference_fields(config):
        if name in INFERENCE_FIELDS:
            from lt3d.detectors import registry

            having = [
                n for n in registry.names() if name in {f.name for f in dataclasses.fields(registry.get(n).config_cls)}
            ]
            raise LT3DError(
                f"`{name}`: {detector or type(config).__name__} has no such setting "
                f"({', '.join(having) or 'no detector'} has)"
            )
        raise LT3DError(
            f"`{name}` is fixed by the checkpoint's training; detect changes only the inference settings "
            f"({', '.join(inference_fields(config))})"
        )
    valid, rule = INFERENCE_FIELDS[name]
    if not valid(value):  # NaN fails every comparison
        raise LT3DError(f"`{name}` must be {rule}, got {value}")
    if name == "inference_variant" and value != "fine" and not config.hierarchy:
        raise LT3DError(f"`inference_variant='{value}'` needs a checkpoint trained with hierarchy")


def with_inference_settings(
    config: Any,
    detector: str,
    *,
    config_file: str | Path | None = None,
    settings: dict[str, Any] | None = None,
    sets: Sequence[str] = (),
    where: str = "`sets`",
) -> Any:
    """A checkpoint's ``config`` with its inference settings changed: first ``config_file`` (TOML
    or JSON; a run's ``config.json`` sets every field to that run's), then ``settings`` (field ->
    value), then each ``key=value`` of ``sets`` in order.

    Raises:
        LT3DError: a change to a field that is not an inference setting (the weights were trained
            for it), a setting this detector lacks, or a value out of its range.
    """
    from lt3d.detectors.config_overrides import apply_config, read_config_file

    for name, value in (settings or {}).items():
        check_inference_setting(config, name, value, detector)
    file_data = read_config_file(config_file, detector) if config_file is not None else None
    new = config if file_data is None else apply_config(config, file_data, [], str(config_file))
    new = dataclasses.replace(new, **(settings or {}))
    new = apply_config(new, None, list(sets), where) if sets else new
    for field in dataclasses.fields(config):
        value = getattr(new, field.name)
        if value != getattr(config, field.name):
            check_inference_setting(config, field.name, value, detector)
    return new

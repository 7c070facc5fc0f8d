"""Parsing of the small option languages shared by the CLI and the pipeline configs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError


def parse_floats(text: str | None, what: str) -> tuple[float, ...] | None:
    """``"0,20,30"`` -> (0.0, 20.0, 30.0); None stays None."""
    if text is None:
        return None
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise LT3DError(f"{what}: expected comma-separated numbers, got '{text}'") from None


def parse_class_values(text: str | None, what: str) -> dict[str, float]:
    """``"adult=1,car=4"`` (``|`` also separates) -> {"adult": 1.0, "car": 4.0}."""
    out: dict[str, float] = {}
    for item in (text or "").replace("|", ",").split(","):
        if not item.strip():
            continue
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise LT3DError(f"{what}: expected class=value pairs, got '{item}'") from None
    return out


def load_radius_per_class(value: Any) -> dict[str, float]:
    """``adult=1|car=4``, a dict, or a JSON file (``{"radius_per_class_m": {...}}`` or a plain map)."""
    if isinstance(value, dict):
        return {str(k): float(v) for k, v in value.items()}
    text = str(value)
    if "=" not in text and (text.lower().endswith(".json") or "/" in text) and not Path(text).is_file():
        raise LT3DError(f"{text}: no such file (a radius per class is class=metres pairs or a JSON file)")
    if Path(text).is_file():
        try:
            spec = json.loads(Path(text).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise LT3DError(f"{text}: not a readable radius JSON ({exc})") from None
        spec = spec.get("radius_per_class_m", spec) if isinstance(spec, dict) else spec
        if not isinstance(spec, dict) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in spec.values()
        ):
            raise LT3DError(
                f"{text}: a radius JSON maps class names to metres "
                '({"radius_per_class_m": {"car": 4, ...}} or {"car": 4, ...})'
            )
        return {str(k): float(v) for k, v in spec.items()}
    return parse_class_values(text, "radius per class (class=metres pairs or a JSON file)")


def check_ranges(values: dict[str, tuple[int | None, int]]) -> None:
    """``{"--flag": (value, minimum)}``: each given integer option at least its minimum, else one
    line naming the flag (None: not given, the preset's value stands).
    """
    for flag, (value, minimum) in values.items():
        if value is not None and value < minimum:
            raise LT3DError(f"{flag} must be >= {minimum}, got {value}")


MAX_SEED = 2**63  # numpy and torch take seeds below this


def check_seeds(values: dict[str, int | None]) -> None:
    """``{"--flag": seed}``: each given seed a whole number in 0 .. 2^63 - 1, checked before any
    work (torch raised "Overflow when unpacking long long" after the world was generated).
    """
    for flag, value in values.items():
        if value is not None and not 0 <= value < MAX_SEED:
            raise LT3DError(f"{flag} must be a whole number in 0 .. 2^63-1, got {value}")

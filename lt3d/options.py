"""Parsing of the small option languages shared by the CLI and the pipeline configs."""

from __future__ import annotations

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

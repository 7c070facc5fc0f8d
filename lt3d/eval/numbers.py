"""How the evaluator writes its numbers: JSON without NaN where JSON needs it, APs for tables."""

from __future__ import annotations

import math
from typing import Any


def json_safe(value: Any) -> Any:
    """NaN/inf -> None, recursively (JSON has no NaN)."""
    if isinstance(value, float):
        return None if not math.isfinite(value) else value
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def format_ap(value: float, digits: int = 3, scale: float = 1.0) -> str:
    """An AP for tables and plots: ``n/a`` when NaN (a group whose classes have no GT)."""
    return "n/a" if value != value else f"{scale * value:.{digits}f}"

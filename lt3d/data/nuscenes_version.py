"""Which ``v1.0-*`` table folder of a nuScenes-format dataroot to read."""

from __future__ import annotations

from pathlib import Path

from lt3d.errors import LT3DError


def resolve_version(dataroot: Path, version: str | None) -> str:
    """The given version, or the single ``v1.0-*`` table folder under ``dataroot``."""
    if version is not None:
        return version
    found = sorted(p.name for p in dataroot.glob("v1.0-*") if p.is_dir()) if dataroot.is_dir() else []
    if len(found) != 1:
        raise LT3DError(f"{dataroot}: pass --version (found: {', '.join(found) or 'no v1.0-* folder'})")
    return found[0]

"""Which ``v1.0-*`` table folder of a nuScenes-format dataroot to read."""

from __future__ import annotations

from pathlib import Path

from lt3d.errors import LT3DError


def resolve_version(dataroot: Path, version: str | None) -> str:
    """The given version, or the single ``v1.0-*`` table folder under ``dataroot``."""
    if not dataroot.is_dir():
        raise LT3DError(f"{dataroot}: no such dataroot folder")
    if version is not None:
        return version
    found = sorted(p.name for p in dataroot.glob("v1.0-*") if p.is_dir())
    if not found:
        raise LT3DError(f"{dataroot}: not a nuScenes-format dataroot (no v1.0-* folder of tables inside)")
    if len(found) > 1:
        raise LT3DError(f"{dataroot}: holds several versions ({', '.join(found)}); pass --version")
    return found[0]

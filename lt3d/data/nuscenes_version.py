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
        # A table folder under another name (v1.01-train, lyft's "train_data", a renamed copy):
        # any folder holding sample.json is one, and --version reads it.
        tables = sorted(p.parent.name for p in dataroot.glob("*/sample.json"))
        hint = (
            f"; its table folder{'s are' if len(tables) > 1 else ' is'} {', '.join(tables)}: "
            f"pass `version='{tables[0]}'`"
            if tables
            else ""
        )
        raise LT3DError(f"{dataroot}: not a nuScenes-format dataroot (no v1.0-* folder of tables inside{hint})")
    if len(found) > 1:
        raise LT3DError(f"{dataroot}: holds several versions ({', '.join(found)}); pass `version`")
    return found[0]

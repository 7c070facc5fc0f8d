"""Compile lt3d's bytecode before a benchmark times whole processes.

``pip install`` compiles a package's modules as it installs them, and an editable install writes
them on its first run, so a user's ``lt3d-fuse`` starts from cached bytecode. A shell that sets
``PYTHONDONTWRITEBYTECODE`` (as this project's machines do) never writes that cache, and every
timed process would compile lt3d's sources again: start-up a user never pays. Python still reads
bytecode that exists, so compiling once here, as the installer does, makes the timed processes
start as installed ones. Not a benchmark itself; the ``bench_*.py`` scripts import it.
"""

from __future__ import annotations

import compileall
import os
from pathlib import Path

import lt3d


def compile_lt3d() -> str:
    """Write lt3d's ``__pycache__`` (what ``pip install`` does) and say so in one line."""
    package = Path(lt3d.__file__).parent
    if not compileall.compile_dir(package, quiet=1):
        raise SystemExit(f"compiling {package} failed")
    writes = "off" if os.environ.get("PYTHONDONTWRITEBYTECODE") else "on"
    return f"lt3d's bytecode compiled as an install does ({package}; this shell's bytecode writes: {writes})"

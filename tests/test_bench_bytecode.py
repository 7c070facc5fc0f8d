"""The process benchmarks time lt3d as installed: after ``scripts/installed_bytecode.py`` a fresh
interpreter with bytecode writes off loads lt3d's command line from ``.pyc`` files, as
Python's own verbose import log reports.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import lt3d

REPO = Path(__file__).resolve().parents[1]


def _modules_compiled_from_source(env: dict[str, str]) -> list[str]:
    proc = subprocess.run(
        [sys.executable, "-v", "-c", "import lt3d.cli"], capture_output=True, text=True, env=env, check=True
    )
    lt3d_dir = str(Path(lt3d.__file__).parent)
    assert f"# code object from {lt3d_dir}" in proc.stderr or f"# code object from '{lt3d_dir}" in proc.stderr
    return [
        line
        for line in proc.stderr.splitlines()
        if line.startswith("# code object from ") and lt3d_dir in line and not line.rstrip("'").endswith(".pyc")
    ]


def test_after_compile_lt3d_cli_loads_from_bytecode_with_writes_off() -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location("installed_bytecode", REPO / "scripts" / "installed_bytecode.py")
    assert spec is not None and spec.loader is not None
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    line = script.compile_lt3d()
    assert str(Path(lt3d.__file__).parent) in line
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    env.pop("PYTHONPYCACHEPREFIX", None)
    assert _modules_compiled_from_source(env) == []

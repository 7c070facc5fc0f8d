"""What several test files share that is not a fixture: the real-data paths, the tiny world's and
the toy study's settings, stderr's error lines, and the skips of absent references and real data.
Test files import it as ``from helpers import ...`` (tests/ is on the path); fixtures stay in
conftest.py.
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path

import pytest

from lt3d.data.synth import SynthConfig

REPO = Path(__file__).resolve().parents[1]
SHARED_REAL = Path(os.environ.get("LT3D_SHARED_REAL", REPO.parent / "shared" / "data" / "real"))
NUSC_KEYFRAME = SHARED_REAL / "nuscenes" / "v1.0-mini_scene-0061_ca9a282c"
NUSC_INFOS = NUSC_KEYFRAME / "n015-2018-07-24-11-22-45+0800.infos.json"
AV2_ROOT = SHARED_REAL / "av2"


@contextlib.contextmanager
def matching_backend(name: str):
    """Force the evaluator's greedy matcher onto one implementation: "numpy" or "numba"
    (``lt3d.eval.matching`` picks by case size; both must give the devkit's numbers).
    """
    import lt3d.eval.matching as matching

    old = matching.BACKEND
    matching.BACKEND = name
    try:
        yield name
    finally:
        matching.BACKEND = old


_PROGRESS_LINE = re.compile(r"^[\w .-]+: (.*\(\+\d+(\.\d+)? s\)|done in \d+(\.\d+)? s)$")


# A stated warning: "warning: ..." (a library LT3DWarning, as the CLI prints it) or "title: warning: ...".
_WARNING_LINE = re.compile(r"^(?:[a-z0-9-]+: )?warning: ")


def error_lines(err: str) -> list[str]:
    """Stderr's lines without the progress lines that long commands print when stderr is not a
    terminal (``title: ... (+12.3 s)``, ``title: done in 4.5 s``): what a user reads as the error.
    """
    return [
        line
        for line in err.strip().splitlines()
        if line and not _PROGRESS_LINE.match(line) and not _WARNING_LINE.match(line)
    ]


def require_reference(module: str, package: str):
    """Import a reference toolkit's ``module``; skip when ``package`` is not installed (a failure
    under ``LT3D_REQUIRE_REFERENCES=1``).
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        reason = f"{package} is not installed (the reference toolkit of this parity test; {exc})"
        if os.environ.get("LT3D_REQUIRE_REFERENCES") == "1":
            pytest.fail(reason + "; LT3D_REQUIRE_REFERENCES=1 makes this a failure")
        pytest.skip(reason)


def require_shared(path: Path) -> Path:
    """Skip (or, in CI, fail) when a real-data fixture is missing."""
    if path.exists():
        return path
    reason = f"real-data fixture {path} is absent (it lives in ../shared, outside this repository)"
    if os.environ.get("LT3D_NO_SKIP") == "1":
        pytest.fail(reason + "; LT3D_NO_SKIP=1 makes this a failure")
    pytest.skip(reason)


def write_simulated_tables(root: Path, n_samples: int, seed: int, lidar_per_sample: int, rgb_per_sample: int) -> Path:
    """A simulated world under ``root``: GT_DIR ``gt`` and ``lidar``/``rgb``/``b2d`` detection tables."""
    from lt3d.sim.detectors import simulate_2d, simulate_lidar, simulate_rgb, simulate_world
    from lt3d.tables import write_parquet
    from lt3d.tables.gt_dir import GTDir, write_gt_dir

    world = simulate_world(n_samples=n_samples, seed=seed)
    write_gt_dir(root / "gt", GTDir(world.gt, world.frames, world.cameras, world.bike_racks))
    write_parquet(simulate_lidar(world, max_per_sample=lidar_per_sample), root / "lidar.parquet")
    write_parquet(simulate_rgb(world, max_per_sample=rgb_per_sample), root / "rgb.parquet")
    write_parquet(simulate_2d(world), root / "b2d.parquet")
    return root


# 3 sweeps: what the CPU presets read (fewer would print the cap note on every train and detect).
WORLD = SynthConfig(scenes=2, samples_per_scene=4, sweeps=3, image_scale=0.1, objects_per_scene=45, seed=11)
FAST = ("--preset", "tiny", "--epochs", "2", "--samples-per-epoch", "4", "--batch-size", "2", "--workers", "0")


# The toy study: one epoch of four samples per detector on a 3-scene world (tests/test_reproduce.py,
# tests/test_study_launchers.py).
TOY_STUDY = (
    "--scenes",
    "3",
    "--samples-per-scene",
    "3",
    "--epochs",
    "1",
    "--samples-per-epoch",
    "4",
    "--batch-size",
    "2",
    "--workers",
    "0",
)

"""The docs cannot drift from the code: every Python snippet in README.md and docs/ runs, the CLI
reference equals what the command definitions generate, and the README stays a front page.
"""

from __future__ import annotations

import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
SNIPPET = re.compile(r"^```python\n(.*?)^```$", re.M | re.S)


def _snippets() -> list[tuple[str, str]]:
    out = []
    for page in PAGES:
        for k, match in enumerate(SNIPPET.finditer(page.read_text())):
            out.append((f"{page.name}#{k + 1}", match.group(1)))
    return out


@pytest.fixture(scope="module")
def docs_data(tmp_path_factory):
    """What the snippets name: simulated train and val tables, and the files ``gt/``, ``cp.parquet``."""
    from lt3d.sim.detectors import simulate_2d, simulate_lidar, simulate_rgb, simulate_world
    from lt3d.tables import write_parquet
    from lt3d.tables.gt_dir import GTDir, write_gt_dir

    root = tmp_path_factory.mktemp("docs")
    world = simulate_world(n_samples=16, seed=1)
    tables = {
        "lidar": simulate_lidar(world, seed=11),
        "rgb": simulate_rgb(world),
        "b2d": simulate_2d(world),
        "cams": world.cameras,
        "gt": world.gt,
        "frames": world.frames,
        "racks": world.bike_racks,
    }
    tokens = list(world.frames.sample_list())
    names = {}
    for split, members in (("train", tokens[:8]), ("val", tokens[8:])):  # two disjoint splits of one world
        for key, table in tables.items():
            keep = np.isin(table.col("sample_token").astype(str), members)
            names[f"{key}_{split}"] = replace(table.filter(keep), samples=tuple(members))
    names.update(
        lidar_table=names["lidar_val"],
        rgb_table=names["rgb_val"],
        boxes2d_table=names["b2d_val"],
        cameras_table=names["cams_val"],
    )
    write_gt_dir(root / "gt", GTDir(names["gt_val"], names["frames_val"], names["cams_val"], names["racks_val"]))
    write_parquet(names["lidar_val"], root / "cp.parquet")
    return root, names


def _marked(where: str, code: str):
    """The README's snippets run in the default tier; the docs pages' in CI's long tier (slow),
    which keeps the default tier under 3 minutes.
    """
    return pytest.param(where, code, id=where, marks=() if where.startswith("README") else pytest.mark.slow)


@pytest.mark.parametrize("where, code", [_marked(w, c) for w, c in _snippets()])
def test_every_python_snippet_runs(where, code, docs_data, monkeypatch):
    root, names = docs_data
    monkeypatch.chdir(root)
    exec(compile(code, where, "exec"), dict(names))


def test_the_cli_reference_is_generated_from_the_commands():
    result = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "tools" / "gen_cli_docs.py"), "--check"], capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr


def test_the_readme_is_a_front_page():
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    # The docs the code cites ship with it.
    assert (REPO / "docs" / "protocol.md").is_file()
    for link in re.findall(r"\]\((docs/[^)#]+)", text):
        assert (REPO / link).is_file(), link


# The reference pages say how to use the code; dated measurements, machine names and paths of one
# machine belong on the results pages (docs/results.md, docs/benchmarks.md) and in docs/notes/.
REFERENCE_PAGES = ["README.md"] + [
    f"docs/{name}.md"
    for name in (
        "index getting-started tables api cli evaluator protocol fusion detectors datasets study cluster testing "
        "architecture"
    ).split()
]
_ISO_DATE = re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b")
_CPU_NAME = re.compile(r"\b(EPYC|Xeon|Ryzen|Threadripper|Core i[3579]|Intel|AMD|Apple M[1-9])\b")
# A path of one machine: a home, work or temporary folder, or ~/ (except the documented default
# cache folder itself, ~/.cache/lt3d-fuse, without anything below it).
_MACHINE_PATH = re.compile(r"(?<![\w.~$])/(?:work|home|root|tmp|Users|mnt|scratch)/|~/(?!\.cache/lt3d-fuse\b(?!/))")


def machine_specific_lines(text: str) -> list[str]:
    """The lines of ``text`` that carry an ISO date, a CPU name or a path of one machine."""
    return [
        f"{i}: {line.strip()}"
        for i, line in enumerate(text.splitlines(), 1)
        if _ISO_DATE.search(line) or _CPU_NAME.search(line) or _MACHINE_PATH.search(line)
    ]


def test_the_refusal_catches_dates_cpu_names_and_machine_paths():
    caught = [
        "measured 2026-12-18 on the machine",
        "2-core AMD EPYC, nothing else running",
        "an Intel Xeon @ 2.0 GHz",
        "git clone /work/main /work/ci",
        "world ~/.cache/lt3d-fuse/worlds/synth-20x20-seed0",
        "see /home/alice/runs",
        "written to /tmp/lt3d-bench/trainval",
    ]
    passed = [
        "cached under `$LT3D_CACHE_DIR`, default `~/.cache/lt3d-fuse`)",
        "python -m pytest -m parity",
        "`lt3d-fuse eval --gt gt_val/ --pred cp.parquet -o eval_cp`",
        "nuScenes v1.0-trainval, 6019 samples",
    ]
    assert all(machine_specific_lines(line) for line in caught), [c for c in caught if not machine_specific_lines(c)]
    assert not any(machine_specific_lines(line) for line in passed), [p for p in passed if machine_specific_lines(p)]


@pytest.mark.parametrize("page", REFERENCE_PAGES)
def test_reference_pages_carry_no_dates_machines_or_machine_paths(page):
    assert (REPO / page).is_file(), page
    found = machine_specific_lines((REPO / page).read_text())
    assert not found, f"{page}: measured figures go to docs/results.md or docs/benchmarks.md:\n" + "\n".join(found)

"""Shared fixtures.

Tests that read the real nuScenes/AV2 fixtures in ``../shared/data/real`` (CC BY-NC-SA, never copied
into this repository) skip with a stated reason where that folder is absent; with
``LT3D_NO_SKIP=1`` (set by ``.ci/run``) the skip becomes a failure.

Tests whose oracle is a reference toolkit that ``.[dev]`` does not install (nuscenes-devkit, av2,
scikit-learn) carry the ``parity`` marker and import it through ``require_reference``: absent, they
skip with a stated reason; with ``LT3D_REQUIRE_REFERENCES=1`` (``.ci/run``'s parity stage, which
installs them) that skip is a failure too.

Tiers (markers, see pyproject.toml): the default run leaves out ``train``, ``e2e`` and ``slow``.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import pytest
from helpers import (
    AV2_ROOT,
    FAST,
    NUSC_INFOS,
    TOY_STUDY,
    WORLD,
    matching_backend,
    require_shared,
    write_simulated_tables,
)
from hypothesis import settings

# Property tests: a quick profile for the default run, a thorough one for CI (HYPOTHESIS_PROFILE=ci).
settings.register_profile("dev", max_examples=20, deadline=None)
settings.register_profile("ci", max_examples=120, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))


def pytest_collection_modifyitems(config, items):
    """Property tests (hypothesis) get the ``property`` marker, so CI can rerun them alone at the
    thorough profile.
    """
    for item in items:
        if getattr(getattr(item, "obj", None), "is_hypothesis_test", False):
            item.add_marker(pytest.mark.property)


@pytest.fixture(params=["numpy", "numba"])
def matcher(request):
    """Runs a test once with each matching implementation."""
    with matching_backend(request.param):
        yield request.param


@pytest.fixture
def nusc_infos() -> Path:
    return require_shared(NUSC_INFOS)


@pytest.fixture
def av2_root() -> Path:
    return require_shared(AV2_ROOT)


@pytest.fixture
def run_cli(capsys):
    """Run ``lt3d-fuse`` in-process: returns (exit_code, stdout, stderr)."""
    from lt3d.cli import main

    def _run(*args: str) -> tuple[int, str, str]:
        code = 0
        try:
            main([str(a) for a in args])
        except SystemExit as exc:
            code = int(exc.code or 0)
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return _run


@pytest.fixture(scope="session")
def small_tables(tmp_path_factory):
    """A 6-sample simulated world (``write_simulated_tables``)."""
    return write_simulated_tables(tmp_path_factory.mktemp("small_tables"), 6, 2, 40, 20)


# --- detector fixtures: a tiny synthetic world and a two-epoch CenterPoint run on it -----------
from lt3d.data.synth import generate  # noqa: E402


@pytest.fixture(scope="session")
def toy_study(tmp_path_factory):
    """``reproduce`` at toy size with the local launcher, run once for the tests that read it:
    (the study folder, what it printed on stdout).
    """
    import io

    from lt3d.cli import main

    out = tmp_path_factory.mktemp("toy") / "study"
    printed, errors = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(errors):
            main(["reproduce", "-o", str(out), *TOY_STUDY])
    except SystemExit as exc:
        if exc.code:
            raise RuntimeError(f"the toy study failed: {errors.getvalue()[-3000:]}") from None
    return out, printed.getvalue()


@pytest.fixture(scope="session")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("detworld")
    generate(root, WORLD)
    return root


@pytest.fixture(scope="session")
def trained(world, tmp_path_factory):
    """A two-epoch centerpoint run on the world's train split (shared by several tests)."""
    from lt3d.cli import main

    run = tmp_path_factory.mktemp("runs") / "cp"
    try:
        main(["train", "centerpoint", "--dataroot", str(world), "-o", str(run), *FAST])
    except SystemExit as exc:
        assert not exc.code
    return run


@pytest.fixture(scope="session")
def overfit_centerpoint(world):
    """The tiny CenterPoint preset overfit on the world's first 2 train frames: 250 AdamW steps on a
    grid cropped to +-25.6 m (a quarter of tiny's cost). Returns (model in eval mode, source, the
    training batch); shared by the detection and the velocity overfit tests.
    """
    from dataclasses import replace

    import torch

    from lt3d.detectors.centerpoint import CenterPoint, centerpoint_presets
    from lt3d.detectors.data.dataset import TrainingSet, collate
    from lt3d.detectors.data.sources import NuScenesLidarSource
    from lt3d.detectors.ops.pillars import PillarGrid

    torch.manual_seed(0)
    tiny = centerpoint_presets()["tiny"]
    cfg = replace(tiny, grid=PillarGrid(range_m=(-25.6, -25.6, -5.0, 25.6, 25.6, 3.0), pillar_m=0.4))
    source = NuScenesLidarSource(world, "v1.0-mini", "train", 3)
    source.sample_tokens = source.sample_tokens[:2]
    model = CenterPoint(cfg, source.taxonomy)
    data = TrainingSet(source, model.targets, model.grid, None, None, None, seed=0)
    batch = collate([data[i] for i in range(len(source))])
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    model.train()
    for _ in range(250):
        losses = model.loss(model(batch["points"], batch["batch_index"], batch["batch_size"]), batch)
        opt.zero_grad()
        losses["loss"].backward()
        opt.step()
    return model.eval(), source, batch

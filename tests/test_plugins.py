"""A detector from another package: registered through the ``lt3d.detectors`` entry-point group,
it is listed, trains and detects through the same commands as the built-in detectors.
"""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest
from helpers import FAST

# It trains (two epochs of four samples): the train tier, which CI runs.
pytestmark = pytest.mark.train

# The other package's module: a micro CenterPoint under its own name and preset (what a
# researcher's variant looks like: a plug-in class, its presets, the model it builds).
TOY_MODULE = """
from dataclasses import replace

from lt3d.detectors.centerpoint import CenterPointPlugin, centerpoint_presets
from lt3d.detectors.models.backbone import BackboneConfig
from lt3d.detectors.ops.pillars import PillarGrid


class ToyPlugin(CenterPointPlugin):
    name = "toydet"
    description = "a toy detector from another package (a micro CenterPoint)"

    @staticmethod
    def presets():
        tiny = centerpoint_presets()["tiny"]
        backbone = BackboneConfig(pillar_channels=8, channels=(16, 16, 16), layers=(0, 0, 0), neck_channels=8,
                                  lag_scale=10.0)
        return {"tiny": replace(tiny, grid=PillarGrid(range_m=(-25.6, -25.6, -5.0, 25.6, 25.6, 3.0), pillar_m=0.8),
                                backbone=backbone, head_channels=16)}
"""


def install_toy_package(root, monkeypatch) -> None:
    """A minimal installed distribution on sys.path: its module and a dist-info folder whose
    entry_points.txt names the plug-in (what pip writes for ``[project.entry-points]``).
    """
    root.mkdir()
    (root / "toydet_pkg.py").write_text(TOY_MODULE)
    dist = root / "toydet-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toydet\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[lt3d.detectors]\ntoydet = toydet_pkg:ToyPlugin\n")
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()


def test_a_plugin_from_another_package_is_listed_trains_and_detects(world, tmp_path, monkeypatch, run_cli):
    from lt3d.data.nuscenes import NuScenesDataset
    from lt3d.detectors import registry
    from lt3d.tables import read_parquet

    install_toy_package(tmp_path / "site", monkeypatch)
    assert registry.names()[:4] == ["centerpoint", "pointpillars", "fcos3d", "centernet2"]
    assert "toydet" in registry.names() and registry.get("toydet").__name__ == "ToyPlugin"
    from lt3d.detectors.contract import DetectorPlugin

    # The contract is checked on the class: a plug-in lacking the engine hooks is not one.
    assert isinstance(registry.get("toydet"), DetectorPlugin)
    assert not isinstance(type("Bare", (), {"name": "bare", "modality": "lidar"}), DetectorPlugin)
    code, out, err = run_cli("detectors")
    assert code == 0 and "toydet" in out, err
    code, out, err = run_cli("detectors", "toydet", "--show-config")
    assert code == 0 and json.loads(out)["head_channels"] == 16 and json.loads(out)["grid"]["pillar_m"] == 0.8, out

    run = tmp_path / "run"
    code, out, err = run_cli("train", "toydet", "--dataroot", world, "-o", run, *FAST)
    assert code == 0, err
    assert (run / "last.pt").is_file()
    pred = tmp_path / "toy.parquet"
    code, out, err = run_cli(
        "detect",
        "toydet",
        "--checkpoint",
        run / "last.pt",
        "--dataroot",
        world,
        "--split",
        "val",
        "--score-threshold",
        "0",
        "-o",
        pred,
    )
    assert code == 0, err
    table = read_parquet(pred)
    val = NuScenesDataset(world, "v1.0-mini").split_samples("val")
    assert table.sample_list() == tuple(val) and len(table) > 0
    assert set(np.unique(table.col("label").astype(str))) <= _classes()
    assert table.provenance[-1]["detector"] == "toydet"


def _classes() -> set[str]:
    from lt3d.taxonomy import load_taxonomy

    return set(load_taxonomy("nuscenes-lt3d").classes)

"""One split of a dataset as one value: the one-of rule is checked when it is made, and the
commands that read a dataset refuse none or several roots before any work.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import error_lines

from lt3d.data.datasets import DatasetSplit
from lt3d.errors import LT3DError


@pytest.mark.parametrize(
    "roots",
    [{}, {"dataroot": "a", "infos": "b.pkl"}, {"dataroot": "a", "av2_root": "c"}, {"infos": "b", "av2_root": "c"}],
)
def test_none_or_several_roots_are_refused_when_made(roots):
    with pytest.raises(LT3DError, match=r"give exactly one of `dataroot` \(nuScenes format\), `infos` or `av2_root`"):
        DatasetSplit(**roots)


def test_a_split_says_its_kind_root_and_place():
    world = DatasetSplit(dataroot="world", split="test")  # type: ignore[arg-type]  # a str is kept as a Path
    assert world.dataroot == Path("world") and world.kind == "nuscenes" and world.root == Path("world")
    assert world.where == "world (split test)" and world.version is None
    infos = DatasetSplit(infos=Path("x/infos_val.pkl"))
    assert infos.kind == "infos" and infos.where == "x/infos_val.pkl"  # an infos file is one split already
    av2 = DatasetSplit(av2_root=Path("av2"), split="val")
    assert av2.kind == "av2" and av2.where == "av2 (split val)"
    with pytest.raises(AttributeError):
        world.split = "val"  # type: ignore[misc]  # frozen


@pytest.mark.parametrize("roots", [[], ["--dataroot", "w", "--av2-root", "a"]])
def test_detect_refuses_the_roots_before_loading_the_checkpoint(roots, run_cli, tmp_path):
    """The checkpoint named does not exist: the roots' error comes first, so nothing was loaded."""
    out = tmp_path / "cp.parquet"
    code, _, err = run_cli("detect", "centerpoint", "--checkpoint", tmp_path / "none.pt", *roots, "-o", out)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1, err
    assert lines[0] == "error: give exactly one of --dataroot (nuScenes format), --infos or --av2-root"
    assert not out.exists()

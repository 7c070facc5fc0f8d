"""Configs a researcher can change (#31 §2): --config files and --set overrides, checked against the
config dataclasses; a run's config.json is what --config reads back.
"""

from __future__ import annotations

import dataclasses
import json

import pytest
from helpers import FAST

from lt3d.detectors import registry
from lt3d.detectors.config_overrides import resolve_config
from lt3d.errors import LT3DError


def plain(cfg) -> dict:
    """The config as JSON data, through dataclasses.asdict (not the code under test's to_dict)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


@pytest.mark.parametrize("name", ["centerpoint", "pointpillars", "fcos3d", "centernet2"])
def test_show_config_round_trips_through_config(name, run_cli, tmp_path):
    code, out, err = run_cli("detectors", name, "--show-config", "--preset", "small")
    assert code == 0, err
    preset = registry.get(name).presets()["small"]
    assert json.loads(out) == plain(preset)
    (tmp_path / "c.json").write_text(out)
    assert resolve_config(registry.get(name), "tiny", config_file=tmp_path / "c.json") == preset


def test_set_and_toml_override_fields_by_path(tmp_path):
    plugin = registry.get("centerpoint")
    tiny = plugin.presets()["tiny"]
    cfg = resolve_config(
        plugin,
        "tiny",
        sets=[
            "train.lr=0.001",
            "head_channels=96",
            "train.augment.flip=false",
            "head=multi-group",
            "train.augment.paste_per_class=[1, 2, 3]",
        ],
    )
    assert cfg.train.lr == 0.001 and cfg.head_channels == 96 and cfg.train.augment.flip is False
    assert cfg.head == "multi-group" and cfg.train.augment.paste_per_class == (1, 2, 3)
    assert cfg.train.epochs == tiny.train.epochs and cfg.grid == tiny.grid  # everything else the preset's
    toml = tmp_path / "run.toml"
    toml.write_text("head_channels = 32\n[train]\nepochs = 2\n")
    cfg = resolve_config(plugin, "tiny", config_file=toml, overrides={"train.epochs": 5}, sets=["train.batch_size=2"])
    # Order: preset, file, shorthand flags, --set.
    assert cfg.head_channels == 32 and cfg.train.epochs == 5 and cfg.train.batch_size == 2


@pytest.mark.parametrize(
    "sets, message",
    [
        (["train.lrr=1"], "unknown config key 'train.lrr' (fields of TrainConfig: epochs, batch_size, lr"),
        (["head_channels=abc"], "'head_channels' must be an integer, not 'abc'"),
        (["train=3"], "'train' is a table of fields (epochs, batch_size"),
        (["train.augment.flip=1"], "'train.augment.flip' must be true or false, not 1"),
        (["lr"], "`sets` takes key=value"),
        (["train.epochs=0"], "`train.epochs` must be >= 1, got 0"),
    ],
)
def test_a_bad_override_is_one_line_naming_it(sets, message, run_cli, world, tmp_path):
    with pytest.raises(LT3DError) as exc:
        resolve_config(registry.get("centerpoint"), "tiny", sets=sets)
    assert message in str(exc.value)
    # The command names --set where the library names its parameter, and config fields plainly.
    said = message.replace("`sets`", "--set").replace("`", "")
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", tmp_path / "r", "--set", sets[0])
    assert code == 1 and len(err.strip().splitlines()) == 1 and said in err and not (tmp_path / "r").exists()


def test_a_runs_config_json_is_what_config_reads_back(trained):
    """The shared two-epoch run was trained with shorthand flags; its config.json, read back with
    --config, gives the checkpoint's config exactly.
    """
    import torch

    stored = torch.load(trained / "last.pt", map_location="cpu", weights_only=True)["config"]
    again = resolve_config(registry.get("centerpoint"), "tiny", config_file=trained / "config.json")
    assert plain(again) == json.loads(json.dumps(stored)) == json.loads((trained / "config.json").read_text())["config"]
    with pytest.raises(LT3DError, match="the config of a centerpoint run, not fcos3d"):
        resolve_config(registry.get("fcos3d"), "tiny", config_file=trained / "config.json")


@pytest.mark.train
def test_eval_during_training_writes_metrics_and_best(world, run_cli, tmp_path):
    """--val-split val --eval-every 1: a row per epoch in val_metrics.csv, equal to what detect +
    eval give for that epoch's checkpoint; best.pt is the best epoch's; the curve is drawn.
    """
    import csv

    run = tmp_path / "run"
    code, _, err = run_cli(
        "train", "centerpoint", "--dataroot", world, "-o", run, *FAST, "--val-split", "val", "--eval-every", 1
    )
    assert code == 0, err
    assert "train: val after epoch 1: Many" in err
    rows = list(csv.DictReader((run / "val_metrics.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2] and (run / "val_curve.png").is_file()
    code, _, err = run_cli("gt", "--dataroot", world, "--split", "val", "-o", tmp_path / "gt_val")
    assert code == 0, err
    for row in rows:
        epoch = row["epoch"]
        code, _, err = run_cli(
            "detect",
            "centerpoint",
            "--checkpoint",
            run / f"epoch_{epoch}.pt",
            "--dataroot",
            world,
            "--split",
            "val",
            "-o",
            tmp_path / f"val{epoch}.parquet",
            "--workers",
            0,
        )
        assert code == 0, err
        code, _, err = run_cli(
            "eval",
            "--gt",
            tmp_path / "gt_val",
            "--pred",
            tmp_path / f"val{epoch}.parquet",
            "-o",
            tmp_path / f"eval{epoch}",
            "--plots",
            "none",
            "-q",
        )
        assert code == 0, err
        groups = json.loads((tmp_path / f"eval{epoch}" / "metrics_summary.json").read_text())["lt3d"]["groups"]
        for g in ("Many", "All"):
            logged, scored = float(row[g]), groups[g]["0"]
            assert logged == pytest.approx(scored, abs=1e-6) or (logged != logged and scored is None)
    best_epoch = max(rows, key=lambda r: float(r["All"]) if r["All"] != "nan" else -1)["epoch"]
    import torch

    best = torch.load(run / "best.pt", map_location="cpu", weights_only=True)
    assert best["epoch"] == int(best_epoch)


@pytest.mark.parametrize(
    "split, message", [("test", "the test split is where figures are reported"), ("train", "is the training split")]
)
def test_eval_during_training_refuses_the_reported_and_the_training_split(split, message, world, run_cli, tmp_path):
    code, _, err = run_cli(
        "train", "centerpoint", "--dataroot", world, "-o", tmp_path / "r", *FAST, "--val-split", split
    )
    assert code == 1 and message in err and not (tmp_path / "r").exists()


def test_detect_set_and_config_are_the_shorthand_flags(trained, world, tmp_path, run_cli):
    """``detect --set`` and ``--config`` change the checkpoint's inference settings as the
    shorthand flags do (the same table), the threshold holds for every box, and a field the
    weights were trained for is refused before any work.
    """
    from lt3d.tables import read_parquet

    base = ["detect", "centerpoint", "--checkpoint", trained / "last.pt", "--dataroot", world, "--split", "val"]
    (tmp_path / "inference.toml").write_text("score_threshold = 0.105\nnms_iou = 0.3\n")
    runs = {
        "flags": ["--score-threshold", "0.105", "--set", "nms_iou=0.3"],
        "sets": ["--set", "score_threshold=0.105", "--set", "nms_iou=0.3"],
        "file": ["--config", tmp_path / "inference.toml"],
    }
    tables = {}
    for name, extra in runs.items():
        code, _, err = run_cli(*base, *extra, "-o", tmp_path / f"{name}.parquet")
        assert code == 0, err
        tables[name] = read_parquet(tmp_path / f"{name}.parquet")
    rows = {name: t.data.drop_columns([]).to_pylist() for name, t in tables.items()}
    assert rows["flags"] == rows["sets"] == rows["file"] and len(rows["flags"]) > 0
    assert (tables["sets"].col("score") >= 0.105).all()
    for extra, message in (
        (["--set", "head_channels=8"], "head_channels is fixed by the checkpoint's training"),
        (["--set", "nms_iou=2"], "nms_iou must be in (0, 1], got 2"),
        (["--score-threshold", "1.5"], "--score-threshold must be in [0, 1], got 1.5"),
        (["--set", "soft_nms_sigma=0.5"], "unknown config key 'soft_nms_sigma' (fields of CenterPointConfig"),
    ):
        code, _, err = run_cli(*base, *extra, "-o", tmp_path / "refused.parquet")
        assert code == 1 and len(err.strip().splitlines()) == 1 and message in err, (extra, err)
        assert not (tmp_path / "refused.parquet").exists()


def test_library_errors_name_parameters_and_the_cli_its_flags(run_cli, world, tmp_path):
    """A Python caller is told about the parameters it passed, a CLI user about the flags."""
    from lt3d.detectors.inference import with_inference_settings

    centernet2 = registry.get("centernet2").presets()["tiny"]
    with pytest.raises(LT3DError) as exc:
        with_inference_settings(centernet2, "centernet2", settings={"class_score_weight": 1.5})
    assert str(exc.value) == "`class_score_weight` must be in [0, 1], got 1.5"
    with pytest.raises(LT3DError) as exc:
        resolve_config(registry.get("centerpoint"), "tiny", overrides={"train.epochs": 0})
    assert str(exc.value) == "`train.epochs` must be >= 1, got 0"
    with pytest.raises(LT3DError) as exc:
        resolve_config(registry.get("fcos3d"), "tiny", overrides={"head": "multi-group"})
    assert str(exc.value) == "`head`: fcos3d has no such setting"
    for extra, message in (
        (["--epochs", "0"], "error: --epochs must be >= 1, got 0"),
        (["--head", "multi-group"], "error: --head: fcos3d has no such setting"),
    ):
        detector = "fcos3d" if "--head" in extra else "centerpoint"
        code, _, err = run_cli("train", detector, "--dataroot", world, "-o", tmp_path / "r", *extra)
        assert code == 1 and err.strip() == message, err

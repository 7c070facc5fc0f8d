"""Training and detection engines on a tiny synthetic world: overfit, exact resume, the CLI's
bad-input guarantees (one line, exit 1, nothing written), and detection on real data.
"""

from __future__ import annotations

import csv
import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch
from helpers import FAST, error_lines


def read_metrics(path):
    with open(path) as fh:
        return [(int(r["step"]), r["loss"], r["parts"]) for r in csv.DictReader(fh)]


def resume_and_compare(run, trained, world, run_cli):
    """``train --resume`` in ``run`` ends with ``trained``'s metrics and weights (the same options)."""
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST, "--resume")
    assert code == 0, err
    assert read_metrics(run / "metrics.csv") == read_metrics(trained / "metrics.csv")
    a = torch.load(trained / "last.pt", weights_only=True)["model"]
    b = torch.load(run / "last.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_train_writes_the_run_folder(trained):
    names = {p.name for p in trained.iterdir()}
    assert {"last.pt", "epoch_1.pt", "epoch_2.pt", "config.json", "metrics.csv", "loss_curve.png"} <= names
    ck = torch.load(trained / "last.pt", weights_only=True)
    assert ck["detector"] == "centerpoint" and ck["epoch"] == 2 and ck["step"] == 4
    assert len(ck["train_samples"]) == 4 and ck["taxonomy"]["name"] == "nuscenes-lt3d"
    assert {"model", "optimizer", "scheduler", "config", "class_stats"} <= set(ck)
    rows = read_metrics(trained / "metrics.csv")
    assert [r[0] for r in rows] == [1, 2, 3, 4] and all(np.isfinite(float(r[1])) for r in rows)
    assert json.loads((trained / "config.json").read_text())["config"]["train"]["epochs"] == 2


def test_resume_continues_exactly(trained, tmp_path, world, run_cli):
    # The state an interruption after epoch 1 leaves on disk, then --resume.
    run = tmp_path / "resumed"
    run.mkdir()
    shutil.copy(trained / "epoch_1.pt", run / "last.pt")
    shutil.copy(trained / "paste_db.npz", run / "paste_db.npz")
    with open(trained / "metrics.csv") as src, open(run / "metrics.csv", "w") as dst:
        dst.writelines(src.readlines()[:3])  # header + the two steps of epoch 1
    resume_and_compare(run, trained, world, run_cli)


def test_a_resume_from_a_mid_epoch_checkpoint_continues_exactly(trained, tmp_path, world, run_cli, monkeypatch):
    """--checkpoint-every 1, a SIGTERM (a scheduler's preemption) during step 4, the second of epoch
    2: last.pt holds step 3, mid-epoch; --resume skips the batch epoch 2 has had and ends with the
    uninterrupted run's weights and metrics (the ``trained`` fixture: the same options).
    """
    import signal

    from lt3d.cli import Interrupted

    run = tmp_path / "mid"
    real_clip, calls = torch.nn.utils.clip_grad_norm_, []

    def clip_then_interrupt(*args, **kwargs):
        calls.append(1)
        if len(calls) == 4:
            raise Interrupted(signal.SIGTERM)  # what the CLI's handler raises on the signal
        return real_clip(*args, **kwargs)

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", clip_then_interrupt)
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST, "--checkpoint-every", 1)
    assert code == 143, err
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", real_clip)
    ck = torch.load(run / "last.pt", weights_only=True)
    assert (ck["epoch"], ck["step"], ck["epoch_step"]) == (1, 3, 1)
    assert [r[0] for r in read_metrics(run / "metrics.csv")] == [1, 2, 3]
    resume_and_compare(run, trained, world, run_cli)
    code, _, err = run_cli(
        "train", "centerpoint", "--dataroot", world, "-o", tmp_path / "x", *FAST, "--checkpoint-every", -1
    )
    assert code != 0 and "--checkpoint-every" in err


def test_detect_writes_a_valid_global_table(trained, world, tmp_path, run_cli):
    from lt3d.data.nuscenes import NuScenesDataset
    from lt3d.tables import read_parquet

    out = tmp_path / "cp.parquet"
    code, stdout, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        trained / "last.pt",
        "--dataroot",
        world,
        "--split",
        "val",
        "-o",
        out,
        "--score-threshold",
        "0.0",
    )
    assert code == 0, err
    table = read_parquet(out)
    ds = NuScenesDataset(world, "v1.0-mini")
    assert table.frame.value == "global" and table.taxonomy == "nuscenes-lt3d"
    assert list(table.samples) == ds.split_samples("val")
    counts = np.unique(table.col("sample_token"), return_counts=True)[1]
    assert counts.max() <= 500
    prov = table.provenance[-1]
    assert prov["detector"] == "centerpoint" and len(prov["checkpoint_sha256"]) == 64 and prov["preset"] == "tiny"
    # global frame: centres near the ego poses of their samples, not near the origin of a LiDAR frame
    frames = ds.gt_tables(ds.split_samples("val")).frames
    ego = dict(zip(frames.col("sample_token"), zip(frames.col("ego_x"), frames.col("ego_y"))))
    d = [
        np.hypot(x - ego[s][0], y - ego[s][1])
        for s, x, y in zip(table.col("sample_token"), table.col("x"), table.col("y"))
    ]
    assert len(d) and max(d) < 75


def test_detect_refuses_an_existing_output_unless_overwrite(trained, world, tmp_path, run_cli):
    from lt3d.tables import read_parquet

    out = tmp_path / "cp.parquet"
    out.write_bytes(b"an earlier result")
    code, _, err = run_cli(
        "detect", "centerpoint", "--checkpoint", trained / "last.pt", "--dataroot", world, "--split", "val", "-o", out
    )
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "already exists; pass --overwrite" in lines[0], err
    assert out.read_bytes() == b"an earlier result"  # untouched
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        trained / "last.pt",
        "--dataroot",
        world,
        "--split",
        "val",
        "-o",
        out,
        "--overwrite",
    )
    assert code == 0, err
    assert read_parquet(out).provenance[-1]["detector"] == "centerpoint"


@pytest.mark.train
def test_overfit_a_few_frames(world, overfit_centerpoint):
    """A few hundred CPU steps on 2 frames: AP at 2 m >= 0.5 on the classes present.

    The grid is cropped to +-25.6 m (a quarter of tiny's cost) and the evaluation range to 24 m
    from the ego, so every evaluated box lies inside the grid.
    """
    from lt3d.data.nuscenes import NuScenesDataset
    from lt3d.detectors.engine.detect import detections_table, run_model
    from lt3d.eval import evaluate, load_config

    model, source, _ = overfit_centerpoint
    dets = run_model(model, source, list(range(len(source))), torch.device("cpu"), 2, 0)

    class _Ck:  # what detections_table needs of a checkpoint
        taxonomy = source.taxonomy

    table = detections_table(dets, source, _Ck, 500, {"tool": "test"})
    ds = NuScenesDataset(world, "v1.0-mini")
    gt = ds.gt_tables(source.sample_tokens)
    eval_cfg = load_config("nuscenes-lt3d", class_range_m={c: 24.0 for c in source.taxonomy.classes})
    report = evaluate(gt.gt, table, eval_cfg, frames=gt.frames, bike_racks=gt.bike_racks)
    present = [c for c, n in report.summary["lt3d"]["num_gt"].items() if n > 0]  # GT within 24 m
    ap2 = {c: report.summary["label_aps"][c]["2.0"] for c in present}
    assert len(ap2) >= 3 and np.mean(list(ap2.values())) >= 0.5, ap2


# --- bad input: one line, exit 1, nothing written ------------------------------------------------


def assert_clean_error(code, err, out_path, needle):
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], err
    assert not out_path.exists()


def test_unknown_detector_lists_the_known_ones(tmp_path, world, run_cli):
    code, _, err = run_cli("train", "yolo3d", "--dataroot", world, "-o", tmp_path / "r")
    assert_clean_error(code, err, tmp_path / "r", "centerpoint, pointpillars")
    code, _, err = run_cli(
        "detect", "yolo3d", "--checkpoint", "synth-tiny", "--dataroot", world, "-o", tmp_path / "x.parquet"
    )
    assert_clean_error(code, err, tmp_path / "x.parquet", "unknown detector 'yolo3d'")


def test_bad_checkpoints(tmp_path, world, trained, run_cli):
    out = tmp_path / "x.parquet"
    code, _, err = run_cli(
        "detect", "centerpoint", "--checkpoint", tmp_path / "none.pt", "--dataroot", world, "-o", out
    )
    assert_clean_error(code, err, out, "checkpoint not found")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes((trained / "last.pt").read_bytes()[:5000])
    code, _, err = run_cli("detect", "centerpoint", "--checkpoint", corrupt, "--dataroot", world, "-o", out)
    assert_clean_error(code, err, out, "not a readable checkpoint")
    code, _, err = run_cli(
        "detect", "pointpillars", "--checkpoint", trained / "last.pt", "--dataroot", world, "-o", out
    )
    assert_clean_error(code, err, out, "a checkpoint of detector 'centerpoint', not 'pointpillars'")
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        trained / "last.pt",
        "--dataroot",
        world,
        "-o",
        out,
        "--taxonomy",
        "av2",
    )
    assert_clean_error(code, err, out, "a checkpoint for taxonomy 'nuscenes-lt3d', not 'av2'")
    other = tmp_path / "other_tax.pt"
    payload = torch.load(trained / "last.pt", weights_only=True)
    payload["taxonomy"] = {"name": "nuscenes", "classes": payload["taxonomy"]["classes"]}
    torch.save(payload, other)
    code, _, err = run_cli("detect", "centerpoint", "--checkpoint", other, "--dataroot", world, "-o", out)
    assert_clean_error(code, err, out, "class list differs from taxonomy 'nuscenes'")


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error on a machine without CUDA")
def test_cuda_without_cuda(tmp_path, world, trained, run_cli):
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", tmp_path / "r", "--device", "cuda")
    assert_clean_error(code, err, tmp_path / "r", "CUDA is not available")
    out = tmp_path / "x.parquet"
    code, _, err = run_cli(
        "detect", "centerpoint", "--checkpoint", trained / "last.pt", "--dataroot", world, "-o", out, "--device", "cuda"
    )
    assert_clean_error(code, err, out, "CUDA is not available")


def test_dataroot_without_lidar_files_and_empty_split(tmp_path, world, trained, run_cli):
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copytree(world / "v1.0-mini", bare / "v1.0-mini")
    shutil.copy(world / "splits.json", bare / "splits.json")
    out = tmp_path / "x.parquet"
    code, _, err = run_cli("detect", "centerpoint", "--checkpoint", trained / "last.pt", "--dataroot", bare, "-o", out)
    assert_clean_error(code, err, out, "have no LiDAR file")
    code, _, err = run_cli("train", "centerpoint", "--dataroot", bare, "-o", tmp_path / "r", *FAST)
    assert_clean_error(code, err, tmp_path / "r", "have no LiDAR file")
    scenes = tmp_path / "scenes.txt"
    scenes.write_text("scene-9999\n")
    code, _, err = run_cli(
        "detect", "centerpoint", "--checkpoint", trained / "last.pt", "--dataroot", world, "-o", out, "--split", scenes
    )
    assert_clean_error(code, err, out, "scene-9999")
    scenes.write_text("")
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", tmp_path / "r", "--split", scenes, *FAST)
    assert_clean_error(code, err, tmp_path / "r", "has no samples")


def test_resume_without_checkpoint(tmp_path, world, run_cli):
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", tmp_path / "r", *FAST, "--resume")
    assert_clean_error(code, err, tmp_path / "r", "no checkpoint")


def test_resume_of_a_run_saved_before_a_config_field_was_added(trained, tmp_path, world, run_cli):
    # A run written before `reg_weight` existed: the stored config lacks it; the field's default
    # (0.25, CenterPointConfig's) is what the run used, so --resume goes on.
    run = tmp_path / "old"
    run.mkdir()
    payload = torch.load(trained / "epoch_1.pt", weights_only=True)
    assert payload["config"]["reg_weight"] == 0.25
    del payload["config"]["reg_weight"]
    torch.save(payload, run / "last.pt")
    shutil.copy(trained / "paste_db.npz", run / "paste_db.npz")
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST, "--resume")
    assert code == 0, err
    assert torch.load(run / "last.pt", weights_only=True)["epoch"] == 2


def test_resume_with_other_options_is_refused(trained, tmp_path, world, run_cli):
    run = tmp_path / "r"
    run.mkdir()
    shutil.copy(trained / "epoch_1.pt", run / "last.pt")
    before = (run / "last.pt").read_bytes()
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST, "--lr", "0.1", "--resume")
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "the options differ" in lines[0] and "train" in lines[0]
    assert (run / "last.pt").read_bytes() == before and sorted(p.name for p in run.iterdir()) == ["last.pt"]


@pytest.mark.parametrize(
    "extra, needle", [(("--seed", "3"), "seed"), (("--split", "val"), "training samples (dataroot/split)")]
)
def test_resume_of_another_seed_or_data_is_refused(trained, tmp_path, world, run_cli, extra, needle):
    """The config alone is not the run: another seed or split would replace the checkpoint's
    training-sample list, which the evaluator's overlap guard reads.
    """
    run = tmp_path / "r"
    run.mkdir()
    shutil.copy(trained / "epoch_1.pt", run / "last.pt")
    before = (run / "last.pt").read_bytes()
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST, *extra, "--resume")
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and needle in lines[0] and "--resume" in lines[0], err
    assert (run / "last.pt").read_bytes() == before


def test_resuming_a_finished_run_keeps_it_as_it_is(trained, tmp_path, world, run_cli):
    """What `reproduce` relies on to reuse a copied training: the options, seed and samples are
    checked, nothing is trained, and the checkpoint's bytes stay the same.
    """
    run = tmp_path / "copied"
    run.mkdir()
    for name in ("last.pt", "epoch_2.pt", "paste_db.npz"):
        shutil.copy(trained / name, run / name)
    before = (run / "last.pt").read_bytes()
    assert torch.load(run / "last.pt", weights_only=True)["epoch"] == 2  # FAST: 2 epochs, finished
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST, "--resume")
    assert code == 0, err
    assert "is finished (2 of 2 epochs); nothing to train" in err
    assert (run / "last.pt").read_bytes() == before
    assert sorted(p.name for p in run.iterdir()) == ["epoch_2.pt", "last.pt", "paste_db.npz"]
    # A copy made with other options is still refused, finished or not.
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST, "--lr", "0.1", "--resume")
    assert code == 1 and "the options differ" in err


def test_resuming_a_finished_run_whose_last_pt_was_cut_writes_it_again(trained, tmp_path, world, run_cli):
    run = tmp_path / "cut"
    run.mkdir()
    shutil.copy(trained / "epoch_2.pt", run / "epoch_2.pt")
    shutil.copy(trained / "paste_db.npz", run / "paste_db.npz")
    (run / "last.pt").write_bytes((trained / "last.pt").read_bytes()[:1000])  # cut mid-write
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST, "--resume")
    assert code == 0, err
    assert "resuming from epoch_2.pt" in err and "nothing to train" in err
    reloaded = torch.load(run / "last.pt", weights_only=True)
    expected = torch.load(trained / "epoch_2.pt", weights_only=True)
    assert reloaded["epoch"] == 2
    assert all(torch.equal(reloaded["model"][k], v) for k, v in expected["model"].items())


@pytest.mark.train
def test_checkpoints_record_their_thread_count(world, tmp_path, run_cli):
    """Bit-reproducibility per seed holds only at one intra-op thread count: the run stores it."""
    before = torch.get_num_threads()
    try:
        code, _, err = run_cli(
            "train", "centerpoint", "--dataroot", world, "-o", tmp_path / "r", *FAST, "--epochs", "1", "--threads", "1"
        )
    finally:
        torch.set_num_threads(before)
    assert code == 0, err
    assert torch.load(tmp_path / "r" / "last.pt", weights_only=True)["threads"] == 1


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, world, run_cli, monkeypatch):
    from lt3d.detectors import centerpoint

    real_loss = centerpoint.CenterPoint.loss
    calls = {"n": 0}

    def flaky(self, out, targets, count_mean=lambda t: t):
        calls["n"] += 1
        losses = real_loss(self, out, targets, count_mean)
        if calls["n"] == 3:  # the first step of epoch 2
            losses["loss"] = losses["loss"] * float("nan")
        return losses

    monkeypatch.setattr(centerpoint.CenterPoint, "loss", flaky)
    run = tmp_path / "r"
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST)
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "not finite at step 3 (epoch 2)" in lines[0] and "last.pt" in lines[0]
    assert torch.load(run / "last.pt", weights_only=True)["epoch"] == 1
    assert not (run / "epoch_2.pt").exists()


def test_detectors_command_lists_the_plugins(run_cli):
    code, out, _ = run_cli("detectors")
    assert code == 0
    for name in ("centerpoint", "pointpillars"):
        line = next(line for line in out.splitlines() if name in line)
        assert "lidar" in line and "boxes3d" in line and "tiny" in line


# --- real data --------------------------------------------------------------------------------


def test_detect_on_the_real_nuscenes_keyframe(nusc_infos, trained, tmp_path, run_cli):
    from lt3d.tables import read_parquet

    out = tmp_path / "real.parquet"
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        trained / "last.pt",
        "--infos",
        nusc_infos,
        "-o",
        out,
        "--score-threshold",
        "0.0",
    )
    assert code == 0, err
    table = read_parquet(out)
    assert table.frame.value == "global" and table.samples == ("ca9a282c9e77460f8360f564131a8af5",)
    assert len(table) > 0
    # global frame: the keyframe's ego is at about (600, 1640) in the Singapore map
    info = json.loads(nusc_infos.read_text())["data_list"][0]
    ego_xy = np.asarray(info["ego2global"])[:2, 3]
    assert np.hypot(table.col("x") - ego_xy[0], table.col("y") - ego_xy[1]).max() < 75


def test_detect_on_the_real_av2_log(av2_root, trained, tmp_path, run_cli):
    from lt3d.tables import read_parquet

    out = tmp_path / "av2.parquet"
    code, _, err = run_cli(
        "detect",
        "centerpoint",
        "--checkpoint",
        trained / "last.pt",
        "--av2-root",
        av2_root / "sensor",
        "--split",
        "val",
        "-o",
        out,
        "--score-threshold",
        "0.0",
    )
    assert code == 0, err
    table = read_parquet(out)
    assert table.frame.value == "ego"
    assert len(table.samples) == 3 and all(":" in s for s in table.samples)  # "{log_id}:{timestamp_ns}"
    assert np.hypot(table.col("x"), table.col("y")).max() < 75  # ego frame: near the origin


@pytest.mark.train
def test_train_logs_to_tensorboard_the_numbers_of_metrics_csv(world, tmp_path, run_cli):
    """--log tensorboard writes event files whose train/loss and parts, step by step, are
    metrics.csv's (read back with TensorBoard's own event reader).
    """
    pytest.importorskip("tensorboard", reason="tensorboard is in the dev extra; --log tensorboard needs it")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", run, *FAST, "--log", "tensorboard")
    assert code == 0, err
    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    with open(run / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    logged = {e.step: e.value for e in events.Scalars("train/loss")}
    assert sorted(logged) == [int(r["step"]) for r in rows] and len(rows) == 4
    for r in rows:
        assert logged[int(r["step"])] == pytest.approx(float(r["loss"]), rel=1e-6)
        for name, value in json.loads(r["parts"]).items():
            (entry,) = [e for e in events.Scalars(f"train/{name}") if e.step == int(r["step"])]
            assert entry.value == pytest.approx(value, rel=1e-5, abs=1e-6)


def test_train_log_option_is_checked_before_any_work(world, tmp_path, run_cli, monkeypatch):
    import sys

    code, _, err = run_cli("train", "centerpoint", "--dataroot", world, "-o", tmp_path / "r", *FAST, "--log", "wandb")
    assert code == 1 and error_lines(err) == ["error: --log must be one of csv, tensorboard, got 'wandb'"], err
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as where the package is not installed
    code, _, err = run_cli(
        "train", "centerpoint", "--dataroot", world, "-o", tmp_path / "r", *FAST, "--log", "tensorboard"
    )
    assert code == 1 and len(error_lines(err)) == 1 and "needs the tensorboard package" in err, err
    assert not (tmp_path / "r").exists()


@pytest.mark.train
def test_the_engine_reports_progress_through_callbacks_and_prints_nothing(world, tmp_path, capfd):
    """train() tells TrainRequest.progress of every optimiser step and .say of its lines (here a
    finished run resumed); the engine itself writes nothing to stdout or stderr.
    """
    from lt3d.data.datasets import DatasetSplit
    from lt3d.detectors import registry
    from lt3d.detectors.config_overrides import resolve_config
    from lt3d.detectors.contract import TrainRequest
    from lt3d.detectors.engine.train import train

    plugin = registry.get("centerpoint")
    sizes = {"train.epochs": 2, "train.samples_per_epoch": 4, "train.batch_size": 2}
    cfg = resolve_config(plugin, "tiny", overrides=sizes)
    source = plugin.open_source(cfg, DatasetSplit(dataroot=world, split="train"))
    steps, lines = [], []
    request = TrainRequest("centerpoint", "tiny", tmp_path / "r", workers=0, progress=steps.append, say=lines.append)
    train(plugin, cfg, source, request)
    # 2 epochs of 4 samples in batches of 2: steps 1-4, the epoch ends at 2 and 4.
    assert [(s.epoch, s.step, s.total_steps, s.epoch_end) for s in steps] == [
        (1, 1, 4, False),
        (1, 2, 4, True),
        (2, 3, 4, False),
        (2, 4, 4, True),
    ]
    assert all(s.epochs == 2 and np.isfinite(s.loss) and s.samples_per_s > 0 for s in steps) and lines == []
    train(plugin, cfg, source, replace(request, resume=True))
    assert len(steps) == 4 and len(lines) == 1 and lines[0].endswith("is finished (2 of 2 epochs); nothing to train")
    out, err = capfd.readouterr()
    assert out == "" and err == "", (out, err)

"""torchrun scale-out with 2 CPU processes (gloo): DDP gradients equal one process on the union
batch; sharded detection equals single-process detection row for row; DDP training runs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import FAST

pytestmark = pytest.mark.slow
TORCHRUN = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]


def run(args, **kw):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(args, capture_output=True, text=True, timeout=600, env=env, **kw)


def assert_same_rows(a, b, exact: tuple[str, ...], close: tuple[str, ...], tol: float) -> None:
    """Two detection tables with the same samples and the same rows in the same order."""
    assert a.samples == b.samples and len(a) == len(b) > 0
    for col in exact:
        assert list(a.col(col)) == list(b.col(col)), col
    for col in close:
        np.testing.assert_allclose(a.col(col), b.col(col), rtol=tol, atol=tol)


def test_ddp_first_step_gradients_equal_the_union_batch(world, tmp_path):
    out = tmp_path / "grads.json"
    proc = run([*TORCHRUN, str(Path(__file__).parent / "support" / "ddp_check.py"), str(world), str(out)])
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["world_size"] == 2 and result["params"] > 20
    assert result["max_rel_diff"] < 1e-9, result


def test_sharded_detection_equals_single_process(world, trained, tmp_path):
    from lt3d.tables import read_parquet

    common = [
        "detect",
        "centerpoint",
        "--checkpoint",
        str(trained / "last.pt"),
        "--dataroot",
        str(world),
        "--split",
        "all",
        "--score-threshold",
        "0.0",
    ]
    single, sharded = tmp_path / "single.parquet", tmp_path / "sharded.parquet"
    p1 = run([sys.executable, "-m", "lt3d", *common, "-o", str(single)])
    assert p1.returncode == 0, p1.stderr[-3000:]
    p2 = run([*TORCHRUN, "-m", "lt3d", *common, "-o", str(sharded)])
    assert p2.returncode == 0, p2.stderr[-3000:]
    assert_same_rows(
        read_parquet(single),
        read_parquet(sharded),
        ("sample_token", "label"),
        ("score", "x", "y", "z", "length", "width", "height", "yaw", "vx", "vy"),
        1e-5,
    )


def test_ddp_training_writes_one_run(world, tmp_path):
    run_dir = tmp_path / "ddp"
    proc = run([*TORCHRUN, "-m", "lt3d", "train", "centerpoint", "--dataroot", str(world), "-o", str(run_dir), *FAST])
    assert proc.returncode == 0, proc.stderr[-3000:]
    import torch

    ck = torch.load(run_dir / "last.pt", weights_only=True)
    assert ck["epoch"] == 2 and ck["step"] == 2  # 4 samples per epoch = 2 processes x batch 2: one step each
    assert len((run_dir / "metrics.csv").read_text().strip().splitlines()) == 3


def test_camera_detectors_under_torchrun(world, tmp_path):
    """FCOS3D trains under DDP (one run written); its sharded detection (images split across the
    ranks, merged per sample by rank 0) equals single-process detection row for row.
    """
    from lt3d.tables import read_parquet

    run_dir = tmp_path / "fcos3d"
    # Quarter-area images (the sharding logic does not depend on the size; the preset's 400 x 225
    # made this CI's third-slowest test).
    proc = run(
        [
            *TORCHRUN,
            "-m",
            "lt3d",
            "train",
            "fcos3d",
            "--dataroot",
            str(world),
            "-o",
            str(run_dir),
            *FAST,
            "--set",
            "image_wh=[200,112]",
        ]
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    import torch

    ck = torch.load(run_dir / "last.pt", weights_only=True)
    assert ck["epoch"] == 2 and ck["step"] == 2
    common = [
        "detect",
        "fcos3d",
        "--checkpoint",
        str(run_dir / "last.pt"),
        "--dataroot",
        str(world),
        "--split",
        "all",
        "--score-threshold",
        "0.0",
    ]
    single, sharded = tmp_path / "single.parquet", tmp_path / "sharded.parquet"
    p1 = run([sys.executable, "-m", "lt3d", *common, "-o", str(single)])
    assert p1.returncode == 0, p1.stderr[-3000:]
    p2 = run([*TORCHRUN, "-m", "lt3d", *common, "-o", str(sharded)])
    assert p2.returncode == 0, p2.stderr[-3000:]
    assert_same_rows(
        read_parquet(single),
        read_parquet(sharded),
        ("sample_token", "label", "camera"),
        ("score", "x", "y", "z", "length", "width", "height", "yaw"),
        1e-4,
    )


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_nodes_through_c10d_rendezvous(world, tmp_path):
    """Two torchrun "nodes" on this machine (one process each, gloo), meeting through the c10d
    rendezvous as nodes of a cluster do: the first DDP step's gradients equal one process on the
    union batch, as for two processes of one node.
    """
    out = tmp_path / "grads.json"
    port = free_port()
    node = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nnodes",
        "2",
        "--nproc-per-node",
        "1",
        "--rdzv-backend",
        "c10d",
        "--rdzv-endpoint",
        f"127.0.0.1:{port}",
        "--rdzv-id",
        "lt3d-test",
        str(Path(__file__).parent / "support" / "ddp_check.py"),
        str(world),
        str(out),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [
        subprocess.Popen(node, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env) for _ in range(2)
    ]
    logs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), "\n".join(log[-2000:] for log in logs)
    result = json.loads(out.read_text())
    assert result["world_size"] == 2 and result["max_rel_diff"] < 1e-9, result


def test_a_restarted_attempt_never_meets_in_the_previous_attempts_keys():
    """A torchrun agent keeps its store over restarts (pytorch/pytorch#135712): a second attempt
    whose rank 0 is slow read rank 0's first-attempt address from it and hung or failed
    ("Connection refused", as in a CI run of the elastic test below). Here a store outlives two
    fake attempts as torchrun's does; in the second, rank 0 joins 5 s after rank 1. Both attempts
    all-reduce. By hand, with the keys shared between attempts, the second attempt hung past 300 s.
    """
    import torch.distributed as dist

    agent = dist.TCPStore("127.0.0.1", 0, is_master=True, wait_for_workers=False)
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "WORLD_SIZE": "2",
        "GROUP_WORLD_SIZE": "1",
        "MASTER_ADDR": "127.0.0.1",
        "MASTER_PORT": str(agent.port),
        "TORCHELASTIC_USE_AGENT_STORE": "True",
        "TORCHELASTIC_MAX_RESTARTS": "1",
    }
    for attempt, rank0_delay_s in ((0, 0), (1, 5)):
        procs = [
            subprocess.Popen(
                [sys.executable, str(Path(__file__).parent / "support" / "attempt_store_check.py"), str(rank0_delay_s)],
                env={**env, "RANK": str(r), "LOCAL_RANK": str(r), "TORCHELASTIC_RESTART_COUNT": str(attempt)},
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            for r in range(2)
        ]
        try:
            logs = [p.communicate(timeout=120)[0] for p in procs]
        finally:  # a hung attempt leaves no worker behind
            for p in procs:
                p.kill()
        assert [p.returncode for p in procs] == [0, 0], (attempt, logs)
        assert all(log.strip().endswith("sum 2") for log in logs), (attempt, logs)


def test_elastic_restart_after_a_lost_worker_resumes_the_run(world, tmp_path):
    """Torchrun --max-restarts 1: one worker is killed (SIGKILL, a lost node) after the first
    mid-epoch checkpoint; torchrun restarts the group, which resumes from last.pt (the restart is
    a resume, not a refused existing run) and ends with the weights of an uninterrupted run.
    """
    import signal
    import time

    import torch

    args = [
        "-m",
        "lt3d",
        "train",
        "centerpoint",
        "--dataroot",
        str(world),
        "--preset",
        "tiny",
        "--epochs",
        "3",
        "--samples-per-epoch",
        "8",
        "--batch-size",
        "2",
        "--workers",
        "0",
        "--checkpoint-every",
        "1",
    ]
    elastic = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        "--max-restarts",
        "1",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    whole = run([*elastic, *args, "-o", str(tmp_path / "whole")])
    assert whole.returncode == 0, whole.stderr[-3000:]

    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [*elastic, *args, "-o", str(killed)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    deadline = time.time() + 300
    while not (killed / "last.pt").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    workers = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
    assert len(workers) == 2, workers
    os.kill(int(max(workers, key=int)), signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert "torchrun restarted the group: resuming the run" in err, err[-3000:]
    a = torch.load(tmp_path / "whole" / "last.pt", weights_only=True)
    b = torch.load(killed / "last.pt", weights_only=True)
    assert (a["epoch"], a["step"]) == (b["epoch"], b["step"]) == (3, 6)
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])

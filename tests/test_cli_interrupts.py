"""SIGINT / SIGTERM on a real subprocess: exit 130 / 143, one line, and no partial output or
temporary file left at the target (the multi-file outputs are written into a temporary folder
that is renamed at the end).
"""

import os
import signal
import subprocess
import sys
import time

import pytest
from helpers import error_lines


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
@pytest.mark.slow
def test_interrupted_synth_exits_with_the_signal_status_and_leaves_nothing(tmp_path, sig, code):
    target = tmp_path / "world"
    # Started with SIGINT ignored, as a shell's background job is: the CLI must still honour it.
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lt3d",
            "synth",
            "-o",
            str(target),
            "--scenes",
            "8",
            "--workers",
            "1",
            "--image-scale",
            "0.25",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    deadline = time.time() + 60
    # Wait until the generator has started writing (its temporary folder exists), then signal.
    while time.time() < deadline and not any(p.name.startswith(".world.") for p in tmp_path.iterdir()):
        if proc.poll() is not None:
            pytest.fail(f"synth ended before it could be interrupted: {proc.communicate()}")
        time.sleep(0.1)
    time.sleep(1.0)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == code, (out, err)
    assert error_lines(err) == [f"error: interrupted ({sig.name})"], err  # after any progress lines
    assert list(tmp_path.iterdir()) == []  # neither the target nor a temporary folder


def test_an_interrupt_wrapped_by_compiled_code_is_still_an_interrupt():
    """A signal inside a numba kernel surfaces as SystemError("... returned a result with an
    exception set") caused by the handler's exception: it must still exit 130/143.
    """
    from lt3d.cli import Interrupted, _interrupted_cause

    try:
        try:
            raise Interrupted(signal.SIGTERM)
        except Interrupted as inner:
            raise SystemError("CPUDispatcher(cast_kernel) returned a result with an exception set") from inner
    except SystemError as outer:
        assert _interrupted_cause(outer).signum == signal.SIGTERM
    assert _interrupted_cause(ValueError("unrelated")) is None


@pytest.mark.slow
def test_worker_processes_leave_interrupts_to_the_parent(tmp_path):
    """Forked workers inherit the CLI's handlers; they must neither print a traceback when the pool
    stops them at the end of a successful run (``Pool.terminate`` sends SIGTERM), nor when a Ctrl-C
    reaches the whole process group: the parent alone reports, once.
    """
    cmd = [
        sys.executable,
        "-m",
        "lt3d",
        "synth",
        "--scenes",
        "4",
        "--samples-per-scene",
        "3",
        "--workers",
        "2",
        "--tables-only",
    ]
    done = subprocess.run([*cmd, "-o", str(tmp_path / "ok")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    target = tmp_path / "interrupted"
    # 400 scenes: about 10 s of generation, so that the Ctrl-C below lands mid-run (40 scenes
    # finished within the second the test waits, on a quiet machine).
    proc = subprocess.Popen(
        [*cmd[:5], "400", *cmd[6:], "-o", str(target)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.time() + 60
    while time.time() < deadline and not any(p.name.startswith(".interrupted.") for p in tmp_path.iterdir()):
        time.sleep(0.1)
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: every process of the group
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert error_lines(err) == ["error: interrupted (SIGINT)"], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok"]


@pytest.mark.slow
def test_sigterm_to_a_training_process_group_is_one_line(world, tmp_path):
    """``kill -TERM -PGID`` (what a job scheduler sends) reaches train and its two data-loader
    workers at once: exit 143, one line, no worker traceback (#29).
    """
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lt3d",
            "train",
            "centerpoint",
            "--dataroot",
            str(world),
            "-o",
            str(run),
            "--preset",
            "tiny",
            "--epochs",
            "50",
            "--samples-per-epoch",
            "8",
            "--batch-size",
            "2",
            "--workers",
            "2",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.time() + 120
    # Training has begun once the first step is logged (the workers are then running).
    while time.time() < deadline and not (run / "metrics.csv").is_file():
        if proc.poll() is not None:
            pytest.fail(f"train ended before it could be interrupted: {proc.communicate()}")
        time.sleep(0.2)
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, (out, err)
    assert "Traceback" not in err and error_lines(err) == ["error: interrupted (SIGTERM)"], err


def test_a_keyboard_interrupt_no_handler_saw_exits_130(run_cli, monkeypatch):
    """A KeyboardInterrupt raised in a command (not through the CLI's signal handler, e.g. by a
    library) is typer's exit 130, which typer returns instead of raising outside standalone mode:
    the CLI exits with it and says so, instead of exiting 0.
    """
    from lt3d.detectors import registry

    def interrupted(*_):
        raise KeyboardInterrupt

    monkeypatch.setattr(registry, "get", interrupted)
    code, _, err = run_cli("detectors", "centerpoint", "--show-config")
    assert code == 130 and err.strip().splitlines()[-1] == "aborted", err

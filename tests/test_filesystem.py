"""Filesystem errors are user errors (hardening §2): a read-only folder, a full disk, an output path
that is an existing folder, a file where a folder is needed. Every writing command answers with one
line naming the path and the cause, exit 1, and leaves nothing behind (no temporary file, no half
report, no folder it created). Faults that need privileges (a read-only mount, a full disk) are
injected at the system-call boundary the writers use, so that these tests run as root and in CI.
"""

from __future__ import annotations

import errno
import os
import tempfile

import pyarrow.parquet as pq
import pytest
from helpers import error_lines


@pytest.fixture
def inputs(small_tables):
    return small_tables


# Each writing command with its output placeholder OUT; `folder` marks commands whose output is a folder.
COMMANDS = {
    "convert": (["convert", "{d}/lidar.parquet", "-o", "OUT.json"], False),
    "filter": (
        [
            "filter",
            "--lidar",
            "{d}/lidar.parquet",
            "--rgb",
            "{d}/rgb.parquet",
            "--radius",
            "2",
            "-o",
            "OUT.parquet",
            "-q",
        ],
        False,
    ),
    "rescore": (
        [
            "rescore",
            "--lidar",
            "{d}/lidar.parquet",
            "--boxes2d",
            "{d}/b2d.parquet",
            "--cameras",
            "{d}/gt/cameras.parquet",
            "-o",
            "OUT.parquet",
            "-q",
        ],
        False,
    ),
    "run": (
        [
            "run",
            "--lidar",
            "{d}/lidar.parquet",
            "--rgb",
            "{d}/rgb.parquet",
            "--stage",
            "filter:radius=2",
            "-o",
            "OUT.parquet",
            "-q",
        ],
        False,
    ),
    "eval": (["eval", "--gt", "{d}/gt", "--pred", "{d}/lidar.parquet", "-o", "OUT", "--no-plots", "-q"], True),
    "sweep": (
        [
            "sweep",
            "--lidar",
            "{d}/lidar.parquet",
            "--rgb",
            "{d}/rgb.parquet",
            "--gt",
            "{d}/gt",
            "--radii",
            "1,4",
            "-o",
            "OUT",
            "--workers",
            "0",
            "-q",
        ],
        True,
    ),
}


def _args(name: str, d, out) -> list[str]:
    return [a.replace("{d}", str(d)).replace("OUT", str(out)) for a in COMMANDS[name][0]]


def _output(name: str, base) -> str:
    args = COMMANDS[name][0]
    return str(base) + args[args.index("-o") + 1][len("OUT") :]


def _listing(root) -> set[str]:
    return {os.path.relpath(os.path.join(dp, f), root) for dp, dns, fs in os.walk(root) for f in fs + dns}


def _one_error_line(code: int, err: str, *needles: str) -> None:
    lines = error_lines(err)
    assert code == 1, err
    assert len(lines) == 1 and lines[0].startswith("error: cannot write"), err
    for needle in needles:
        assert needle in lines[0], err
    assert "Traceback" not in err


@pytest.mark.parametrize("name", [n for n, (_, folder) in COMMANDS.items() if not folder])
def test_output_that_is_an_existing_folder(name, inputs, run_cli, tmp_path):
    target = _output(name, tmp_path / "out")
    os.makedirs(target)
    (tmp_path / "out.keep").write_text("x")
    code, _, err = run_cli(*_args(name, inputs, tmp_path / "out"))
    _one_error_line(code, err, target, "existing folder")
    assert _listing(tmp_path) == {os.path.basename(target), "out.keep"}


@pytest.mark.parametrize("name", list(COMMANDS))
def test_output_below_a_file(name, inputs, run_cli, tmp_path):
    (tmp_path / "afile").write_text("not a folder")
    code, _, err = run_cli(*_args(name, inputs, tmp_path / "afile" / "sub" / "out"))
    _one_error_line(code, err, str(tmp_path / "afile"), "is a file, not a folder")
    assert _listing(tmp_path) == {"afile"}
    assert (tmp_path / "afile").read_text() == "not a folder"


@pytest.mark.parametrize("name", list(COMMANDS))
def test_read_only_folder(name, inputs, run_cli, tmp_path, monkeypatch):
    # What a read-only mount answers when a temporary is created in it (as root, chmod would not stop us).
    def refuse(*args, dir=None, prefix="", suffix="", **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.path.join(dir or "", prefix + "XXXX" + suffix))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    monkeypatch.setattr(tempfile, "mkdtemp", refuse)
    code, _, err = run_cli(*_args(name, inputs, tmp_path / "out"))
    _one_error_line(code, err, _output(name, tmp_path / "out"), "Read-only file system")
    assert _listing(tmp_path) == set()


@pytest.mark.parametrize("name", list(COMMANDS))
def test_full_disk_mid_write_leaves_nothing(name, inputs, run_cli, tmp_path, monkeypatch):
    """The disk fills while the output's bytes are written: the partial temporary is removed, and
    so are the missing parent folders the command created.
    """
    real_write_table = pq.write_table
    real_write_text = type(tmp_path).write_text

    def full_after_some_bytes(write):
        def _write(*args, **kwargs):
            write(*args, **kwargs)  # some bytes reached the disk, then it was full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        return _write

    monkeypatch.setattr(pq, "write_table", full_after_some_bytes(real_write_table))
    monkeypatch.setattr(type(tmp_path), "write_text", full_after_some_bytes(real_write_text))
    nested = tmp_path / "new" / "deeper" / "out"
    code, _, err = run_cli(*_args(name, inputs, nested))
    lines = error_lines(err)
    assert code == 1 and len(lines) == 1 and "No space left on device" in lines[0], err
    assert lines[0].startswith("error: cannot write " + str(tmp_path / "new" / "deeper")), err
    assert ".tmp" not in lines[0]  # the message names the output, not our temporary
    assert _listing(tmp_path) == set()


def test_input_that_is_a_folder_or_unreadable(inputs, run_cli, tmp_path):
    code, _, err = run_cli("convert", tmp_path, "-o", tmp_path / "x.json")
    assert code == 1 and len(error_lines(err)) == 1 and str(tmp_path) in err, err
    assert "Traceback" not in err and not (tmp_path / "x.json").exists()

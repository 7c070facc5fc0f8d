"""Writing files safely: atomic writes (temporary sibling + rename), the umask's modes, one-line
errors naming the output, and the refusals that protect inputs and earlier outputs.

The ground floor of the package's I/O: table readers/writers and the format converters build on it.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError

PARQUET_SUFFIXES = (".parquet", ".pq")  # what the table readers and writers take for Parquet


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (read in 1 MiB chunks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def input_records(inputs: dict[str, str | Path | None]) -> dict[str, dict[str, str]]:
    """``{role: {"path", "sha256"}}`` for each given input file (a folder: its path only), for a
    command's provenance entry: which files, exactly, an output was made from.
    """
    out = {}
    for role, path in inputs.items():
        if path is None:
            continue
        p = Path(path)
        out[role] = {"path": str(p.resolve())}
        if p.is_file():
            out[role]["sha256"] = file_sha256(p)
    return out


def check_file_output(output: str | Path, inputs: list[Any], overwrite: bool) -> None:
    """The output rules of every command that writes one file, checked before any work: never over
    one of its ``inputs``, a folder where a file is asked for is refused, and an existing file is
    replaced only with ``overwrite``.
    """
    path = Path(output)
    if path.is_dir():
        raise LT3DError(f"cannot write {output}: it is an existing folder; give the output file's path")
    refuse_overwriting_inputs(output, inputs)
    refuse_existing_output(output, overwrite)


def check_report_folder(output: str | Path, overwrite: bool) -> None:
    """The output rule of a report command (eval, eval2d, sweep, compare): a folder that holds
    anything is refused unless ``overwrite``; then the report's files replace their namesakes and
    everything else in the folder stays (``atomic_output_dir``). A file where the folder should
    be is refused.
    """
    path = Path(output)
    if path.exists() and not path.is_dir():
        raise LT3DError(f"{output}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise LT3DError(
            f"{output}: the folder is not empty; pass `overwrite=True` to replace the report's files in it, "
            "or choose another folder"
        )


def refuse_existing_output(output: str | Path, overwrite: bool) -> None:
    """An output file that already exists is refused unless ``overwrite``: a rerun with other
    settings must not silently replace an earlier result. A folder where a file is asked for is
    the writer's error to name.
    """
    if not overwrite and Path(output).is_file():
        raise LT3DError(f"{output} already exists; pass `overwrite=True` to replace it, or choose another output")


def refuse_overwriting_inputs(output: str | Path, inputs: list[str | Path]) -> None:
    """An output path equal to an input path is refused before any work is done."""
    out = Path(output).resolve()
    for inp in inputs:
        if inp is not None and Path(inp).resolve() == out:
            raise LT3DError(f"output {output} is the same file as input {inp}; refusing to overwrite an input")


def _make_parents(path: Path) -> Path | None:
    """Create ``path``'s missing parent folders; return the topmost one created (removed again if
    the write fails, so that a failed command leaves nothing behind), or None.
    """
    created = None
    for parent in path.parents:
        if parent.exists():
            break
        created = parent
    path.parent.mkdir(parents=True, exist_ok=True)
    return created


def write_error(path: Path, exc: OSError) -> LT3DError:
    """One line naming the output path and the cause of a filesystem failure (read-only folder,
    full disk, a folder where a file is expected, a file where a folder is needed).
    """
    if isinstance(exc, IsADirectoryError) and path.is_dir():
        return LT3DError(f"cannot write {path}: it is an existing folder (give a file path)")
    blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        return LT3DError(f"cannot write {path}: {blocking} is a file, not a folder")
    return LT3DError(f"cannot write {path}: {exc.strerror or exc}")


@contextlib.contextmanager
def _removed_on_failure(path: Path, tmp_suffix: str, make_tmp: Callable[..., str]) -> Iterator[str]:
    """The shared core of the atomic writers: create missing parents and a temporary sibling, yield
    it, and on any failure or interruption remove the temporary and the parents created; an
    OSError becomes an LT3DError naming ``path``.
    """
    try:
        created = _make_parents(path)
    except OSError as exc:
        raise write_error(path, exc) from exc
    tmp = None
    try:
        tmp = make_tmp(prefix=f".{path.name}.", suffix=tmp_suffix, dir=path.parent)
        try:
            yield tmp
        except BaseException:
            if os.path.isdir(tmp):
                shutil.rmtree(tmp, ignore_errors=True)
            elif os.path.exists(tmp):
                os.unlink(tmp)
            raise
    except BaseException as exc:
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        if isinstance(exc, OSError) and _concerns_output(exc, path):
            raise write_error(path, exc) from exc
        if isinstance(exc, LT3DError) and tmp and tmp in str(exc):
            # A file written inside a temporary output folder: name where it was going.
            raise LT3DError(str(exc).replace(tmp, str(path))) from exc
        raise


def _concerns_output(exc: OSError, path: Path) -> bool:
    """Whether a filesystem error came from writing ``path`` (or its temporary), rather than from
    reading some input inside the ``with`` block (that error keeps its own file name).
    """
    names = [str(n) for n in (exc.filename, exc.filename2) if n]
    targets = [str(path), *(str(p) for p in path.parents)]
    tmp_prefix = str(path.parent / f".{path.name}.")
    return not names or any(n in targets or n.startswith(tmp_prefix) for n in names)


def _mkstemp_path(*, prefix: str, suffix: str, dir: Path) -> str:
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=dir)
    os.close(fd)
    return tmp


def umask_mode(directory: bool = False) -> int:
    """The mode ``open``/``mkdir`` would give a new file (0o666) or folder (0o777) under the
    process umask: mkstemp/mkdtemp create 0600/0700, and a rename keeps the temporary's mode.
    """
    return (0o777 if directory else 0o666) & ~_process_umask()


def _process_umask() -> int:
    """The process umask, read without changing it where the OS reports it (Linux's
    /proc/self/status): setting it to learn it (``os.umask``) is visible to other threads for a
    moment, and a file they create then would get mode 0666.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, write: Callable[[str], object], *, tmp_suffix: str = ".tmp") -> None:
    """Call ``write(tmp_path)`` then rename onto ``path``: readers never see a partial file, and a
    failure (LT3DError naming ``path`` for filesystem errors) leaves nothing behind. ``tmp_suffix``
    is for writers that insist on an extension (``np.savez``).
    """
    path = Path(path)
    with _removed_on_failure(path, tmp_suffix, _mkstemp_path) as tmp:
        write(tmp)
        if path.is_dir():
            raise IsADirectoryError(21, "Is a directory", str(path))
        os.chmod(tmp, umask_mode())
        os.replace(tmp, path)


@contextlib.contextmanager
def atomic_output_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary sibling folder to write a multi-file output into; on success its files
    replace the same names in ``path`` (or it becomes ``path``), on any failure or interruption it
    is removed. Readers never see half a report.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise LT3DError(f"cannot write {path}: it exists and is not a folder")
    with _removed_on_failure(path, ".tmp", tempfile.mkdtemp) as tmp_name:
        tmp = Path(tmp_name)
        yield tmp
        if path.exists():
            _merge_into(tmp, path)
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            os.chmod(tmp, umask_mode(directory=True))
            os.replace(tmp, path)


def final_paths(written: Iterable[str | Path], tmp: Path, path: str | Path) -> list[Path]:
    """Where files written into ``atomic_output_dir``'s temporary folder ``tmp`` stand once it has
    become (or been merged into) ``path``.
    """
    return [Path(path) / Path(p).relative_to(tmp) for p in written]


def _merge_into(src: Path, dst: Path) -> None:
    """Move ``src``'s files onto their namesakes under ``dst``, folder by folder: a subfolder of
    ``dst`` (a report's ``plots/``) keeps the files that are not the new output's.
    """
    for entry in src.iterdir():
        target = dst / entry.name
        if entry.is_dir() and not entry.is_symlink():
            if target.is_dir() and not target.is_symlink():
                _merge_into(entry, target)
                continue
            if target.exists() or target.is_symlink():
                target.unlink()
            os.chmod(entry, umask_mode(directory=True))
        elif target.is_dir() and not target.is_symlink():
            raise LT3DError(f"cannot write {target}: a folder is in the way of the report's file")
        os.replace(entry, target)


def write_text(path: str | Path, text: str) -> None:
    def _write(tmp: str) -> None:
        Path(tmp).write_text(text)

    atomic_write_bytes(path, _write)


@contextlib.contextmanager
def removed_on_failure(folder: str | Path) -> Iterator[Path]:
    """A multi-step command's output folder: if the block fails or is interrupted, what it wrote is
    removed (the folder itself too when the block created it), so a re-run is not blocked by
    half an output. The folder must be new or empty on entry.
    """
    folder = Path(folder)
    existed = folder.exists()
    try:
        yield folder
    except BaseException:
        if folder.exists():
            shutil.rmtree(folder, ignore_errors=True)
            if existed:
                folder.mkdir(exist_ok=True)
        raise

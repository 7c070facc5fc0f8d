"""The ``lt3d-fuse`` command line (typer).

Library code raises ``LT3DError``; only ``main`` turns it into an error message on stderr and exit
code 1, with no traceback. A command's module is imported only when that command runs
(``lt3d.cli.app``), and heavy modules only inside the commands, so ``--help`` is fast and never
imports torch.
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType
from typing import TYPE_CHECKING, TextIO

import typer

from lt3d.cli.app import app, load_command
from lt3d.errors import LT3DError

if TYPE_CHECKING:
    from lt3d.cli.terms import Flag

_WORKER_PREFIX = "Caught LT3DError in DataLoader worker"


def _error_lines(message: str) -> list[str]:
    """The lines to print. An error raised in a torch data-loader worker comes back wrapped in the
    worker's traceback; only its own message (the last line) is for the user.
    """
    lines = message.splitlines()
    if lines and lines[0].startswith(_WORKER_PREFIX):
        return [lines[-1].split("LT3DError: ", 1)[-1]]
    return lines


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived: unwinds like KeyboardInterrupt, so that temporary outputs are
    removed on the way out (``atomic_write_bytes``, ``atomic_output_dir``).
    """

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _interrupted_cause(exc: BaseException) -> Interrupted | None:
    """The Interrupted in ``exc``'s cause/context chain, if any."""
    seen = set()
    link: BaseException | None = exc
    while link is not None and id(link) not in seen:
        if isinstance(link, Interrupted):
            return link
        seen.add(id(link))
        link = link.__cause__ or link.__context__
    return None


def _show_library_warnings() -> None:
    """Library warnings (``lt3d.errors.LT3DWarning``) as one ``warning: ...`` line on stderr,
    without Python's file and line; other warnings as Python shows them.
    """
    import warnings

    from lt3d.errors import LT3DWarning

    shown = warnings.showwarning

    def show(
        message: Warning | str,
        category: type[Warning],
        filename: str,
        lineno: int,
        file: TextIO | None = None,
        line: str | None = None,
    ) -> None:
        if issubclass(category, LT3DWarning):
            print(f"warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show


def _command_flags(argv: list[str]) -> dict[str, Flag]:
    """The options of the command ``argv`` runs, by parameter name, so that an error names the
    parameters as that command's options (``lt3d.cli.terms``).
    """
    from lt3d.cli.terms import command_flags

    name = next((a for a in argv if not str(a).startswith("-")), None)
    return command_flags(load_command(str(name)) if name is not None else None)


def _exit_interrupted(exc: Interrupted) -> None:
    print(f"error: interrupted ({signal.Signals(exc.signum).name})", file=sys.stderr)
    sys.exit(128 + exc.signum)


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signum)


def _install_signal_handlers() -> None:
    # Explicitly, because a process started in the background by a shell inherits SIGINT ignored,
    # and SIGTERM's default kills without unwinding (temporary files would be left behind).
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _raise_interrupted)
        signal.signal(signal.SIGTERM, _raise_interrupted)


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app, turning domain and filesystem errors into one line per problem and
    exit 1; SIGINT exits 130 and SIGTERM 143 with one line, leaving no partial output.
    """
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    _install_signal_handlers()
    _show_library_warnings()
    from lt3d.pandas_block import command_of, pandas_blocked

    try:
        # pyarrow's pandas import is start-up time that no table command uses (lt3d.pandas_block).
        with pandas_blocked(command_of(sys.argv[1:] if argv is None else argv)):
            code = app(args=argv, standalone_mode=False)
        # Outside standalone mode typer returns (not raises) the status of an Exit it made itself,
        # e.g. 130 for a KeyboardInterrupt that no signal handler of ours turned into Interrupted.
        if isinstance(code, int) and code:
            if code == 130:
                print("aborted", file=sys.stderr)
            sys.exit(code)
    except Interrupted as exc:
        _exit_interrupted(exc)
    except LT3DError as exc:
        from lt3d.cli.terms import in_command_terms

        flags = _command_flags(sys.argv[1:] if argv is None else argv)
        for line in _error_lines(str(exc)):
            print(f"error: {in_command_terms(line, flags)}", file=sys.stderr)
        sys.exit(1)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        print("aborted", file=sys.stderr)
        sys.exit(130)
    except ModuleNotFoundError as exc:
        if exc.name != "torch":
            raise
        # torch is the optional 'detectors' extra: evaluation and fusion run without it.
        print(
            "error: this command runs the detectors, which need PyTorch: pip install 'lt3d-fuse[detectors]' "
            "(the CPU wheel: pip install torch==2.13.0)",
            file=sys.stderr,
        )
        sys.exit(1)
    except OSError as exc:
        # Filesystem errors are user errors: the atomic writers already name their output; this
        # catches the rest (an input that is a folder, an unreadable file) with the file's name.
        interrupted = _interrupted_cause(exc)
        if interrupted is not None:
            _exit_interrupted(interrupted)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        sys.exit(1)
    except Exception as exc:
        # A signal that arrives inside compiled code (a numba kernel) comes back wrapped in a
        # SystemError whose cause is our Interrupted.
        interrupted = _interrupted_cause(exc)
        if interrupted is not None:
            _exit_interrupted(interrupted)
        # Usage errors (missing or bad options): click's exception, vendored by recent typer
        # versions, so recognised by its interface rather than its class.
        code = getattr(exc, "exit_code", None)
        if hasattr(exc, "show") and isinstance(code, int):
            exc.show()
            sys.exit(code)
        raise
    finally:
        if threading.current_thread() is threading.main_thread():
            for sig, handler in previous.items():
                signal.signal(sig, handler)

"""Worker processes that leave interrupts to the parent.

A forked worker inherits the CLI's SIGINT/SIGTERM handlers, which raise ``Interrupted`` to unwind
the parent's temporary outputs. In a worker that only prints a traceback: Ctrl-C reaches the whole
process group, and ``Pool.terminate`` stops workers with SIGTERM. So workers ignore SIGINT (the
parent handles it and stops them) and die quietly on SIGTERM.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    from multiprocessing.pool import Pool

T = TypeVar("T")


def quiet_worker_signals(*_: object) -> None:
    """Initializer of a ``multiprocessing.Pool`` worker (``Pool(initializer=...)``): SIGINT ignored,
    SIGTERM the default (``Pool.terminate`` stops workers with it).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def quiet_loader_worker_signals(*_: object) -> None:
    """``worker_init_fn`` of a torch DataLoader: its workers ignore SIGINT and leave on SIGTERM
    with exit status 0.

    A SIGTERM to the process group (a scheduler stopping a job) used to kill them by the signal
    first, and torch's SIGCHLD handler in the parent then raised "DataLoader worker ... is killed
    by signal: Terminated" from the loader's ``__del__`` while the parent unwound its own SIGTERM
    (a traceback after the one-line message). A worker that exits normally is no error to that
    handler. SIGTERM must still end a worker: multiprocessing stops daemonic children with it
    when the parent exits, and joins them without a timeout.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_quietly)


def _exit_quietly(*_: object) -> None:
    import os

    os._exit(0)


def fork_pool(workers: int) -> Pool:
    """A fork-context ``multiprocessing.Pool`` of ``workers`` processes with quiet signals."""
    return mp.get_context("fork").Pool(workers, initializer=quiet_worker_signals)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


# Below this many rows a range, threads cost more than they save.
MIN_ROWS_PER_THREAD = 20000


def map_row_chunks(fn: Callable[[int, int], T], n_rows: int) -> list[T]:
    """``[fn(lo, hi), ...]`` over contiguous row ranges that cover ``range(n_rows)`` in order, run
    in threads, one range a CPU (a single call when there are fewer than 2 x
    ``MIN_ROWS_PER_THREAD`` rows). For kernels that release the GIL (numba ``nogil=True``) and
    whose rows are independent, so that concatenating the results in order equals one call on all
    rows.
    """
    chunks = min(usable_cpus(), max(1, n_rows // MIN_ROWS_PER_THREAD))
    if chunks <= 1:
        return [fn(0, n_rows)]
    from concurrent.futures import ThreadPoolExecutor

    edges = [n_rows * i // chunks for i in range(chunks + 1)]
    with ThreadPoolExecutor(chunks) as pool:
        return list(pool.map(fn, edges[:-1], edges[1:]))

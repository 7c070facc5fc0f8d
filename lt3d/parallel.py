"""Worker processes that leave interrupts to the parent.

A forked worker inherits the CLI's SIGINT/SIGTERM handlers, which raise ``Interrupted`` to unwind
the parent's temporary outputs. In a worker that only prints a traceback: Ctrl-C reaches the whole
process group, and ``Pool.terminate`` stops workers with SIGTERM. So workers ignore SIGINT (the
parent handles it and stops them) and die quietly on SIGTERM.
"""

from __future__ import annotations

import multiprocessing as mp
import signal


def quiet_worker_signals(*_) -> None:
    """Initializer of a worker process (``Pool(initializer=...)``, ``DataLoader(worker_init_fn=...)``)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def quiet_loader_worker_signals(*_) -> None:
    """``worker_init_fn`` of a torch DataLoader: its workers ignore SIGINT and SIGTERM alike.

    A SIGTERM to the process group (a scheduler stopping a job) would otherwise kill them first,
    and torch's SIGCHLD handler in the parent then raises "DataLoader worker ... is killed by
    signal: Terminated" from the loader's ``__del__`` while the parent unwinds its own SIGTERM
    (a traceback after the one-line message). Ignoring it, the workers leave when the parent's
    loader shuts them down (or when their watchdog sees the parent gone)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def fork_pool(workers: int):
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


def map_row_chunks(fn, n_rows: int) -> list:
    """``[fn(lo, hi), ...]`` over contiguous row ranges that cover ``range(n_rows)`` in order, run
    in threads, one range a CPU (a single call when there are fewer than 2 x
    ``MIN_ROWS_PER_THREAD`` rows). For kernels that release the GIL (numba ``nogil=True``) and
    whose rows are independent, so that concatenating the results in order equals one call on all
    rows."""
    chunks = min(usable_cpus(), max(1, n_rows // MIN_ROWS_PER_THREAD))
    if chunks <= 1:
        return [fn(0, n_rows)]
    from concurrent.futures import ThreadPoolExecutor

    edges = [n_rows * i // chunks for i in range(chunks + 1)]
    with ThreadPoolExecutor(chunks) as pool:
        return list(pool.map(fn, edges[:-1], edges[1:]))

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


def fork_pool(workers: int):
    """A fork-context ``multiprocessing.Pool`` of ``workers`` processes with quiet signals."""
    return mp.get_context("fork").Pool(workers, initializer=quiet_worker_signals)

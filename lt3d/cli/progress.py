"""Progress display for long commands: a rich spinner on stderr with the current stage."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator


@contextlib.contextmanager
def stage_progress(title: str, enabled: bool = True) -> Iterator[Callable[[str], None]]:
    """Yields ``say(message)``; shows ``title: message (elapsed)`` while the block runs."""
    if not enabled:
        yield lambda _msg: None
        return
    from rich.console import Console

    console = Console(stderr=True)
    start = time.time()
    with console.status(f"{title}: starting") as status:
        def say(message: str) -> None:
            status.update(f"{title}: {message} ({time.time() - start:.1f} s)")

        yield say
    console.print(f"{title}: done in {time.time() - start:.1f} s", style="dim")

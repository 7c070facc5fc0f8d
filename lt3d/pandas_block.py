"""Keep pyarrow from importing pandas in the table-level commands.

pyarrow imports pandas the first time it builds an array, and Arrow's numpy conversion tries again
at every ``to_numpy`` until the import succeeds (to recognise pandas inputs and pandas' NaT;
apache/arrow#34994): where pandas is installed that is 0.2-0.4 s of every ``lt3d-fuse`` command
that reads a table, and those commands never hand pandas objects to pyarrow nor use pandas.
``main`` runs the commands of ``BLOCKED_FOR`` inside ``pandas_blocked``: ``import pandas`` fails
fast there, pyarrow records pandas as absent, and the block is lifted when the command returns, so
``Table.to_pandas`` works again afterwards in the same process (pyarrow retries the import for
conversions that need pandas).

Only those commands: the detector commands import torch, which asks ``importlib.util.find_spec``
about optional packages (pandas among them) and must get an answer, not an error; they run for
minutes, where 0.3 s does not matter.

No heavy imports at module level: ``main`` imports this before ``--help``.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

# The commands that only read, check, fuse, evaluate and write tables (no torch, no plugins).
BLOCKED_FOR = frozenset(
    {"eval", "eval2d", "filter", "rescore", "latefuse", "calibrate", "run", "sweep", "gt", "convert"}
)


class _RefusePandas:
    """A meta-path finder that fails ``import pandas`` (a ``None`` entry in ``sys.modules`` would
    not do: Cython's import, which pyarrow's probe uses, returns it as the module).
    """

    @staticmethod
    def find_spec(name: str, path: object = None, target: object = None) -> None:
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError("lt3d-fuse table commands do not import pandas (lt3d.pandas_block)", name=name)
        return None


def command_of(argv: list[str]) -> str | None:
    """The subcommand named by ``argv`` (its first word that is not an option), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


@contextmanager
def pandas_blocked(command: str | None) -> Iterator[None]:
    """Within the block ``import pandas`` raises ImportError when ``command`` is one of
    ``BLOCKED_FOR`` and pandas is not imported yet; otherwise the block changes nothing.
    """
    if command not in BLOCKED_FOR or "pandas" in sys.modules:
        yield
        return
    finder = _RefusePandas()
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)

"""Keep pyarrow from importing pandas in command-line processes.

pyarrow imports pandas the first time it builds an array, and Arrow's numpy conversion tries again
at every ``to_numpy`` until the import succeeds (to recognise pandas inputs and pandas' NaT;
apache/arrow#34994): where pandas is installed that is 0.2-0.4 s of every ``lt3d-fuse`` command
that reads a table, and no command hands pandas objects to pyarrow or uses pandas. ``main`` runs
the command inside ``pandas_blocked``: ``import pandas`` fails fast there, pyarrow records pandas
as absent, and the block is lifted when the command returns, so ``Table.to_pandas`` works again
afterwards in the same process (pyarrow retries the import for conversions that need pandas).

No heavy imports at module level: ``main`` imports this before ``--help``.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager


class _RefusePandas:
    """A meta-path finder that fails ``import pandas`` (a ``None`` entry in ``sys.modules`` would
    not do: Cython's import, which pyarrow's probe uses, returns it as the module)."""

    @staticmethod
    def find_spec(name: str, path=None, target=None):
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError("lt3d-fuse commands do not import pandas (lt3d.pandas_probe)", name=name)
        return None


@contextmanager
def pandas_blocked() -> Iterator[None]:
    """Within the block ``import pandas`` raises ImportError, unless pandas is already imported."""
    if "pandas" in sys.modules:
        yield
        return
    finder = _RefusePandas()
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)

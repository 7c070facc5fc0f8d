"""The one domain error type raised by library code.

The CLI catches it, prints its message (one line per problem) and exits 1 without a traceback.
A message names the parameters of the call in backticks, as a Python caller passes them:
```radius_m` must be > 0``, ``pass `overwrite=True` to replace it``; the CLI says each as the
running command's option (``lt3d.cli.terms``). Library messages never name a command's flags.
"""


class LT3DError(Exception):
    """Bad input or an impossible request; the message says what and where."""

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        self.problems = list(problems) if problems else [message]
        super().__init__(message if not problems else "\n".join([message, *problems]))


class LT3DWarning(UserWarning):
    """Something a result must be read with (boxes a stage could not use, ...). The CLI prints it
    once as ``warning: ...``; in Python it is a warning of this class (``warnings`` filters apply).
    """


def warn(message: str) -> None:
    import warnings

    warnings.warn(message, LT3DWarning, stacklevel=3)


def summarise_items(items: list[str], limit: int = 5) -> str:
    """``a, b, c (and 7 more)``: the first few offending items and a count, for error messages."""
    head = ", ".join(items[:limit])
    return head if len(items) <= limit else f"{head} (and {len(items) - limit} more)"

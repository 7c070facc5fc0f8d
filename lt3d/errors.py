"""The one domain error type raised by library code.

The CLI catches it, prints its message (one line per problem) and exits 1 without a traceback.
"""


class LT3DError(Exception):
    """Bad input or an impossible request; the message says what and where."""

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        self.problems = list(problems) if problems else [message]
        super().__init__(message if not problems else "\n".join([message, *problems]))


def summarise_items(items: list[str], limit: int = 5) -> str:
    """``a, b, c (and 7 more)``: the first few offending items and a count, for error messages."""
    head = ", ".join(items[:limit])
    return head if len(items) <= limit else f"{head} (and {len(items) - limit} more)"

"""The one domain error type raised by library code.

The CLI catches it, prints its message (one line per problem) and exits 1 without a traceback.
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


# Advice a library error gives in its callers' terms: "pass <parameter>=<value> ..." for Python.
# The CLI shows the option of the running command that sets it (``advice_for_command``), or leaves
# the advice out where the command has no such option.
PARAMETER_FLAGS: dict[str, str] = {
    "allow_missing_samples=True": "--allow-missing-samples",
    "max_boxes_policy='truncate'": "--max-boxes-policy truncate",
    "allow_train_overlap=True": "--allow-train-overlap",
    "allow_calibration_overlap=True": "--allow-calibration-overlap",
}


def advice_for_command(message: str, options: set[str]) -> str:
    """``message`` with each parameter advice turned into the command's flag, and every piece of
    advice naming a flag the command does not have (``options``: its option strings) left out:
    a user is never told to pass an option the command lacks.
    """
    import re

    for phrase, flag in PARAMETER_FLAGS.items():
        if phrase in message:
            message = message.replace(phrase, flag)
    bracketed = re.compile(r"\s*\((?:or\s+)?(?:pass|give)\s+(?P<flag>--[a-z0-9-]+)[^()]*\)")
    clause = re.compile(r"(?P<lead>[;,]?\s*(?:or\s+)?)(?:pass|give)\s+(?P<flag>--[a-z0-9-]+)[^;]*")

    def keep_or_drop(match: "re.Match[str]") -> str:
        return match.group(0) if match.group("flag") in options else ""

    message = bracketed.sub(keep_or_drop, message)
    out = clause.sub(keep_or_drop, message)
    return re.sub(r"\s*;\s*(;|$)", r"\1", out).rstrip(" ;,")

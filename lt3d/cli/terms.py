"""Library errors said in the running command's terms.

Library code names its parameters in backticks (``lt3d.errors``): ```radius_m` must be > 0``,
``pass `overwrite=True` to replace it``. A command says each such name as the option that sets
it (``--radius must be > 0``, ``pass --overwrite to replace it``), and leaves out advice to pass a
parameter it has no option for: a user is never told of an option the command lacks. A
backticked name the command has no option for stays as it is (a parameter of the library, or a
quoted field of a file), or, with ``plain``, loses its backticks (a config's field names).
"""

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from lt3d.errors import LT3DError

# A parameter as library messages name it: `name` or `name=value` (dotted for config fields).
_PARAMETER = re.compile(r"`(?P<name>[A-Za-z_][\w.]*)(?:=(?P<value>[^`]*))?`")
# Advice to pass a parameter: "(pass `x=1` ...)" in brackets, or a clause "; pass `x=1` ...".
_ADVICE_IN_BRACKETS = re.compile(r"\s*\((?:or\s+)?(?:pass|give)\s+`(?P<name>[\w.]+)[^`]*`[^()]*\)")
_ADVICE_CLAUSE = re.compile(r"[;,]?\s*(?:or\s+)?(?:pass|give)\s+`(?P<name>[\w.]+)[^`]*`(?:[^;()]|\([^()]*\))*")


@dataclass(frozen=True)
class Flag:
    """The option that sets a parameter: ``--overwrite``; ``negative`` is a boolean's ``--no-...``."""

    option: str
    negative: str | None = None
    takes_value: bool = True


def command_flags(command: Any) -> dict[str, Flag]:
    """The options of a click ``command``, by the name of the parameter each sets."""
    flags = {}
    for param in getattr(command, "params", []):
        if getattr(param, "param_type_name", "") != "option" or param.name is None:
            continue
        longest = max(param.opts, key=len)
        negative = max(param.secondary_opts, key=len) if param.secondary_opts else None
        flags[param.name] = Flag(longest, negative, takes_value=not getattr(param, "is_flag", False))
    return flags


def _said(match: "re.Match[str]", flags: Mapping[str, Flag], plain: bool) -> str:
    name, value = match.group("name"), match.group("value")
    flag = flags.get(name)
    if flag is None:
        return match.group(0)[1:-1] if plain else match.group(0)
    if value is None:
        return flag.option
    if not flag.takes_value:
        return (flag.negative or flag.option) if value == "False" else flag.option
    return f"{flag.option} {value.strip(chr(39) + chr(34))}"


def in_command_terms(text: str, flags: Mapping[str, Flag], plain: bool = False) -> str:
    """``text`` with each backticked parameter said as its option in ``flags``, and the advice to
    pass a parameter that has none left out; with ``plain`` every other backticked name loses its
    backticks.
    """

    def keep_or_drop(match: "re.Match[str]") -> str:
        return match.group(0) if match.group("name") in flags else ""

    text = _ADVICE_IN_BRACKETS.sub(keep_or_drop, text)
    text = _ADVICE_CLAUSE.sub(keep_or_drop, text)
    text = re.sub(r"\s*;\s*(;|$)", r"\1", text).rstrip(" ;,")
    return _PARAMETER.sub(lambda match: _said(match, flags, plain), text)


def error_in_command_terms(error: LT3DError, flags: Mapping[str, Flag], plain: bool = False) -> LT3DError:
    """``error`` with every line of its message in the command's terms (``in_command_terms``)."""
    lines = [in_command_terms(line, flags, plain) for line in str(error).splitlines()]
    return LT3DError(lines[0], lines[1:] or None)

"""Detector configs a researcher can change: a TOML/JSON file and ``key=value`` overrides,
checked against the frozen config dataclasses.

``lt3d-fuse train NAME --config run.toml --set train.lr=0.001 --set head_channels=96`` starts from
the preset, merges the file (a run's ``config.json`` is a complete one: it reproduces that run's
config exactly), then applies each ``--set`` in order. A key names a field by its dotted path
(``train.augment.flip``); an unknown key or a value of the wrong type is one line naming it and
what is allowed. Values are TOML literals (``0.001``, ``true``, ``"multi-group"``, ``[2, 4, 6]``);
a bare word is taken as a string.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, get_type_hints

from lt3d.detectors.config import from_dict, to_dict
from lt3d.errors import LT3DError


def read_config_file(path: str | Path, detector: str | None = None) -> dict[str, Any]:
    """A config file's fields: TOML (``.toml``) or JSON (anything else). A run's ``config.json``
    (the run's metadata with the config under ``config``) gives its ``config``; one written by
    another detector than ``detector`` is refused.
    """
    path = Path(path)
    try:
        text = path.read_text()
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except OSError as exc:
        raise LT3DError(f"{path}: cannot read the config ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LT3DError(
            f"{path}: not a readable {'TOML' if path.suffix.lower() == '.toml' else 'JSON'} config ({exc})"
        ) from None
    if not isinstance(data, dict):
        raise LT3DError(f"{path}: a config is a table of fields, not a {type(data).__name__}")
    if "format" in data and isinstance(data.get("config"), dict):  # a run folder's config.json
        if detector is not None and data.get("detector") not in (None, detector):
            raise LT3DError(f"{path}: the config of a {data.get('detector')} run, not {detector}")
        result: dict[str, Any] = data["config"]
        return result
    return data


def _merge(base: dict[str, Any], extra: dict[str, Any], cls: type, where: str, prefix: str = "") -> dict[str, Any]:
    """``extra`` merged into ``base`` (both ``to_dict`` shaped), each key checked against ``cls``."""
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    out = dict(base)
    for key, value in extra.items():
        if key not in names:
            raise LT3DError(
                f"{where}: unknown config key '{prefix}{key}' (fields of {cls.__name__}: {', '.join(names)})"
            )
        hint = hints[key]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise LT3DError(
                    f"{where}: '{prefix}{key}' is a table of fields "
                    f"({', '.join(f.name for f in dataclasses.fields(hint))}), not {value!r}"
                )
            out[key] = _merge(base.get(key) or {}, value, hint, where, f"{prefix}{key}.")
        else:
            out[key] = _checked(value, hint, f"{prefix}{key}", where)
    return out


def _checked(value: Any, hint: Any, key: str, where: str) -> Any:
    """``value`` if it fits the field's annotation (ints may stand for floats; lists for tuples)."""
    if _fits(value, hint):
        return list(value) if isinstance(value, tuple) else value
    raise LT3DError(f"{where}: '{key}' must be {_describe(hint)}, not {value!r}")


def _fits(value: Any, hint: Any) -> bool:
    origin = typing.get_origin(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_fits(v, args[0]) for v in value)
        return len(args) == len(value) and all(_fits(v, a) for v, a in zip(value, args))
    if origin is dict:
        return isinstance(value, dict)
    if origin is typing.Literal:
        return value in typing.get_args(hint)
    return isinstance(value, hint) if isinstance(hint, type) else True


def _describe(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(h) for h in typing.get_args(hint))
    if hint is type(None):
        return "none"
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0])}"
        return f"a list of {len(args)} values ({', '.join(_describe(a) for a in args)})"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(
        hint, getattr(hint, "__name__", str(hint))
    )


def parse_assignment(text: str) -> tuple[list[str], Any]:
    """``"train.lr=0.001"`` -> (["train", "lr"], 0.001): the value as a TOML literal, a bare word
    as a string.
    """
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise LT3DError(f"`sets` takes key=value (e.g. train.lr=0.001), got '{text}'")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return [k.strip() for k in key.split(".")], value


def apply_config(
    cfg: Any, file_data: dict[str, Any] | None = None, assignments: Sequence[str] = (), where: str = "config"
) -> Any:
    """``cfg`` (a preset) with ``file_data`` merged in and then each ``key=value`` assignment; the
    result is validated by the dataclasses themselves (their own range checks run).
    """
    cls = type(cfg)
    data = to_dict(cfg)
    if file_data:
        data = _merge(data, file_data, cls, where)
    for text in assignments:
        path, value = parse_assignment(text)
        nested: Any = value
        for key in reversed(path):
            nested = {key: nested}
        data = _merge(data, nested, cls, f"`sets` {text}")
    try:
        return from_dict(cls, data)
    except (TypeError, ValueError) as exc:
        raise LT3DError(f"{where}: {exc}") from None


def resolve_config(
    plugin: Any,
    preset: str,
    *,
    config_file: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    sets: list[str] | None = None,
    where: str = "`sets`",
) -> Any:
    """A training config: ``plugin``'s ``preset``, then ``config_file`` (TOML or JSON; a run's
    ``config.json`` reproduces that run's config), then ``overrides`` (dotted field path ->
    value, e.g. ``{"train.epochs": 3}``), then each ``key=value`` of ``sets`` in order.

    Raises:
        LT3DError: an unknown preset, field or value type, or a training size out of range
            (``train.epochs``, ``train.batch_size``, ``train.samples_per_epoch`` >= 1, ``train.lr`` > 0).
    """
    presets = plugin.presets()
    if preset not in presets:
        raise LT3DError(f"unknown preset '{preset}' for {plugin.name}; known: {', '.join(presets)}")
    cfg = presets[preset]
    overrides = dict(overrides or {})
    head = overrides.get("head")
    if head is not None and not hasattr(cfg, "head"):
        raise LT3DError(f"`head`: {plugin.name} has no such setting")
    if head is not None and head not in ("group-free", "multi-group"):
        raise LT3DError(f"`head` must be group-free or multi-group, got '{head}'")
    assignments = [f"{key}={json.dumps(value)}" for key, value in overrides.items()]
    file_data = read_config_file(config_file, plugin.name) if config_file is not None else None
    cfg = apply_config(cfg, file_data, [*assignments, *(sets or [])], str(config_file or where))
    train = cfg.train
    for name, value in (
        ("epochs", train.epochs),
        ("batch_size", train.batch_size),
        ("samples_per_epoch", train.samples_per_epoch),
    ):
        if value is not None and value < 1:
            raise LT3DError(f"`train.{name}` must be >= 1, got {value}")
    if not (train.lr > 0):
        raise LT3DError(f"`train.lr` must be > 0, got {train.lr}")
    return cfg

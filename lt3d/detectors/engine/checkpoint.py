"""Checkpoints: atomic writes, validation on load, the bundled ``synth-tiny`` weights.

A checkpoint is a ``torch.save`` dict of plain data and tensors (loaded with
``weights_only=True``): ``format``, ``detector``, ``config`` (the resolved config as data),
``taxonomy`` (name and class list), ``class_stats``, ``model`` (state dict), and for training
checkpoints ``optimizer``, ``scheduler``, ``epoch`` (epochs completed), ``step`` and
``train_samples`` (the training split's sample tokens).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import torch

from lt3d.detectors import registry
from lt3d.detectors.base import ClassStats
from lt3d.detectors.config import from_dict
from lt3d.detectors.contract import LoadedCheckpoint
from lt3d.errors import LT3DError
from lt3d.files import atomic_write_bytes, file_sha256
from lt3d.taxonomy import load_taxonomy

FORMAT = "lt3d-detector-checkpoint/1"
BUNDLED = ("synth-tiny",)


def bundled_path(detector: str, name: str) -> Path:
    """Path of a checkpoint shipped as package data (``lt3d/detectors/weights/<detector>-<name>.pt``)."""
    return Path(str(resources.files("lt3d.detectors").joinpath("weights", f"{detector}-{name}.pt")))


def save_checkpoint(payload: dict[str, Any], path: Path) -> None:
    """``torch.save`` to a temp file in the same folder, then rename: never a partial checkpoint."""
    atomic_write_bytes(path, lambda tmp: torch.save(payload, tmp))


def read_payload(path: str | Path) -> dict[str, Any]:
    """A checkpoint file's dict as saved (plain data and tensors), unvalidated: what a bookkeeper
    reads (its ``epoch``, ``config``, ``threads``); errors as ``torch.load`` raises them.
    """
    result: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
    return result


def resolve_checkpoint_path(detector: str, spec: str | Path) -> Path:
    """A file path, or the name of a bundled checkpoint (``synth-tiny``)."""
    if str(spec) in BUNDLED:
        path = bundled_path(detector, str(spec))
        if not path.is_file():
            raise LT3DError(
                f"no bundled '{spec}' checkpoint for {detector} (expected {path}); "
                f"make it with scripts/tools/train_bundled.py"
            )
        return path
    path = Path(spec)
    if path.is_dir():
        if (path / "last.pt").is_file():
            return path / "last.pt"  # a run folder: its latest checkpoint
        raise LT3DError(
            f"{path}: a folder without last.pt; give a checkpoint file (a run folder's last.pt or "
            "epoch_N.pt), or a bundled name: " + ", ".join(BUNDLED)
        )
    if not path.is_file():
        raise LT3DError(f"{path}: checkpoint not found (give a file, or a bundled name: {', '.join(BUNDLED)})")
    return path


def load_checkpoint(detector: str, spec: str | Path, taxonomy: str | None = None) -> LoadedCheckpoint:
    """Load and validate a checkpoint for ``detector``.

    Raises ``LT3DError`` (one line) when the file is missing, unreadable or corrupt, is not an
    lt3d checkpoint, was written by another detector, or (with ``taxonomy``) uses another taxonomy.
    """
    plugin = registry.get(detector)
    path = resolve_checkpoint_path(detector, spec)
    import warnings

    try:
        with warnings.catch_warnings():
            # torch's message on a pickle that runs code advises weights_only=False: never ours to give
            warnings.simplefilter("ignore")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types on corrupt/truncated files
        if "weights_only" in str(exc) or "Unsupported global" in str(exc):
            raise LT3DError(
                f"{path}: not a checkpoint this toolkit wrote (it holds Python objects beyond tensors "
                "and plain data; refused unread)"
            ) from None
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:200]
        raise LT3DError(f"{path}: not a readable checkpoint ({first})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise LT3DError(f"{path}: not an lt3d detector checkpoint (no '{FORMAT}' format tag)")
    if payload.get("detector") != detector:
        raise LT3DError(f"{path}: a checkpoint of detector '{payload.get('detector')}', not '{detector}'")
    tax_info = payload.get("taxonomy") or {}
    try:
        tax = load_taxonomy(tax_info.get("name", ""))
    except LT3DError as exc:
        raise LT3DError(f"{path}: checkpoint taxonomy: {exc}") from None
    if list(tax.classes) != list(tax_info.get("classes", [])):
        raise LT3DError(f"{path}: its class list differs from taxonomy '{tax.name}' as installed")
    if taxonomy is not None and taxonomy != tax.name:
        raise LT3DError(f"{path}: a checkpoint for taxonomy '{tax.name}', not '{taxonomy}'")
    try:
        config = from_dict(plugin.config_cls, payload["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise LT3DError(f"{path}: config does not fit {detector} ({exc})") from None
    stats = ClassStats.from_dict(payload["class_stats"]) if payload.get("class_stats") else None
    return LoadedCheckpoint(path, file_sha256(path), payload, config, tax, stats, plugin)


def build_model(ck: LoadedCheckpoint) -> torch.nn.Module:
    """The checkpoint's model with its weights, in eval mode, float32."""
    model = ck.plugin.build(ck.config, ck.taxonomy, ck.class_stats)
    state = {k: v.float() if v.is_floating_point() else v for k, v in ck.payload["model"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise LT3DError(
            f"{ck.path}: weights do not fit the model its config describes ({str(exc).splitlines()[0][:200]})"
        ) from None
    result: torch.nn.Module = model.eval()
    return result

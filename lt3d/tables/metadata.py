"""The lt3d key-value metadata of an Arrow schema: what a table says about itself.

Parquet files, Arrow streams (``pa.table(t)``, DuckDB, polars via Arrow) and pandas' ``attrs``
carry the same keys (``lt3d.kind``, ``lt3d.frame``, ``lt3d.taxonomy``, ``lt3d.provenance``,
``lt3d.samples``, ``lt3d.extra``). This module decodes them into checked Python values; a corrupt
value is an error naming the key and where it was read.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from lt3d.errors import LT3DError
from lt3d.tables.schema import (
    META_EXTRA,
    META_FRAME,
    META_KIND,
    META_PROVENANCE,
    META_SAMPLES,
    META_TAXONOMY,
    Frame,
    TableKind,
)


@dataclass(frozen=True)
class TableMetadata:
    """Decoded lt3d metadata; each field None (or empty) when the source does not say it."""

    kind: TableKind | None = None
    frame: Frame | None = None
    taxonomy: str | None = None
    provenance: tuple[dict[str, Any], ...] = ()
    samples: tuple[str, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (enums as their strings): what ``DataFrame.attrs['lt3d']`` holds."""
        return {
            "kind": self.kind.value if self.kind else None,
            "frame": self.frame.value if self.frame else None,
            "taxonomy": self.taxonomy,
            "provenance": [dict(p) for p in self.provenance],
            "samples": list(self.samples) if self.samples is not None else None,
            "extra": dict(self.extra),
        }


def _decode(meta: dict[bytes, bytes], key: bytes, where: str) -> str | None:
    value = meta.get(key)
    if value is None:
        return None
    try:
        return value.decode()
    except UnicodeDecodeError:
        raise LT3DError(f"{where}: corrupt lt3d metadata '{key.decode()}' (not UTF-8)") from None


def _decode_json(meta: dict[bytes, bytes], key: bytes, where: str, expected: type, default: Any) -> Any:
    """A JSON metadata value of the ``expected`` type; a corrupt one is an error naming the key."""
    text = _decode(meta, key, where)
    if text is None:
        return default
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LT3DError(f"{where}: corrupt lt3d metadata '{key.decode()}' (not JSON: {exc.msg})") from None
    if not isinstance(value, expected):
        raise LT3DError(
            f"{where}: corrupt lt3d metadata '{key.decode()}' (a JSON {type(value).__name__}, "
            f"expected a {expected.__name__})"
        )
    return value


def decode_metadata(meta: dict[bytes, bytes] | None, where: str) -> TableMetadata:
    """Checked lt3d metadata of an Arrow schema's key-value metadata (other keys are ignored)."""
    meta = dict(meta or {})
    kind = _decode(meta, META_KIND, where)
    if kind is not None and kind not in {k.value for k in TableKind}:
        raise LT3DError(f"{where}: unknown table kind '{kind}' in metadata")
    frame = _decode(meta, META_FRAME, where)
    if frame is not None and frame not in {f.value for f in Frame}:
        raise LT3DError(
            f"{where}: corrupt lt3d metadata 'lt3d.frame' ('{frame}', expected {' or '.join(f.value for f in Frame)})"
        )
    provenance = _decode_json(meta, META_PROVENANCE, where, list, [])
    if not all(isinstance(step, dict) for step in provenance):
        raise LT3DError(f"{where}: corrupt lt3d metadata 'lt3d.provenance' (expected a list of objects)")
    samples = _decode_json(meta, META_SAMPLES, where, list, None)
    if samples is not None and not all(isinstance(t, str) for t in samples):
        raise LT3DError(f"{where}: corrupt lt3d metadata 'lt3d.samples' (expected a list of sample tokens)")
    return TableMetadata(
        kind=TableKind(kind) if kind else None,
        frame=Frame(frame) if frame else None,
        taxonomy=_decode(meta, META_TAXONOMY, where),
        provenance=tuple(provenance),
        samples=tuple(samples) if samples is not None else None,
        extra=_decode_json(meta, META_EXTRA, where, dict, {}),
    )


def metadata_from_dict(values: dict[str, Any] | None, where: str) -> TableMetadata:
    """``TableMetadata`` from the plain dict ``as_dict`` writes (a pandas frame's ``attrs['lt3d']``)."""
    if not values:
        return TableMetadata()
    if not isinstance(values, dict):
        raise LT3DError(f"{where}: lt3d metadata must be a dict, got {type(values).__name__}")
    encoded = {}
    for key, meta_key in (("kind", META_KIND), ("frame", META_FRAME), ("taxonomy", META_TAXONOMY)):
        if values.get(key) is not None:
            encoded[meta_key] = str(values[key]).encode()
    for key, meta_key in (("provenance", META_PROVENANCE), ("samples", META_SAMPLES), ("extra", META_EXTRA)):
        if values.get(key) is not None:
            encoded[meta_key] = json.dumps(values[key]).encode()
    return decode_metadata(encoded, where)

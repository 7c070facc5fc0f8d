"""Which samples made a table's detectors: training fingerprints in provenance, and the guard
that refuses to score a detector on samples it trained on.

``detect`` appends a provenance entry with a ``training`` record: the checkpoint's training
samples as a count, their SHA-256 (sorted tokens, newline-joined) and the tokens themselves.
Fusion stages append their own entry to the LiDAR table's provenance and copy the ``training``
records of their evidence tables (RGB, 2D) under ``evidence_training``, so a fused table still
knows every detector that shaped its boxes or scores. ``check_training_overlap`` reads them all.

The guard fails closed: a record whose token list was removed or does not match its digest
(edited by hand) is treated as overlapping every sample, since it can no longer prove otherwise.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from lt3d.errors import LT3DError
from lt3d.tables.table import Table


def samples_digest(samples: Iterable[str]) -> str:
    """sha256 of the sorted sample tokens, newline-joined."""
    return hashlib.sha256("\n".join(sorted(str(s) for s in samples)).encode()).hexdigest()


def training_record(
    detector: str, checkpoint: str, checkpoint_sha256: str, samples: Iterable[str] | None
) -> dict[str, Any]:
    """The ``training`` record ``detect`` writes; ``samples`` None: the checkpoint does not say."""
    record = {"detector": detector, "checkpoint": checkpoint, "checkpoint_sha256": checkpoint_sha256}
    if samples is None:
        return {**record, "num_samples": None, "samples_sha256": "", "samples": []}
    tokens = sorted(str(s) for s in samples)
    return {**record, "num_samples": len(tokens), "samples_sha256": samples_digest(tokens), "samples": tokens}


def training_records(table: Table) -> list[dict[str, Any]]:
    """Every training record of ``table``'s provenance: its detectors' and its evidence's."""
    records = []
    for entry in table.provenance:
        if isinstance(entry.get("training"), dict):
            records.append(entry["training"])
        for nested in entry.get("evidence_training") or ():
            if isinstance(nested, dict):
                records.append(nested)
    return records


def evidence_records(*tables: Table | None) -> list[dict[str, Any]]:
    """What a fusion stage copies from its evidence tables (``evidence_training``)."""
    return [r for t in tables if t is not None for r in training_records(t)]


@dataclass(frozen=True)
class Overlap:
    """One detector's training samples among the evaluated samples."""

    detector: str
    checkpoint: str
    num_train_samples: int | None
    overlapping: tuple[str, ...]
    reason: str  # "" when the record is intact, else why it cannot be trusted

    def to_dict(self) -> dict[str, Any]:
        return {
            "detector": self.detector,
            "checkpoint": self.checkpoint,
            "num_train_samples": self.num_train_samples,
            "num_overlapping": len(self.overlapping),
            "overlapping_samples": list(self.overlapping),
            "untrusted_record": self.reason,
        }


def _overlap(record: dict[str, Any], evaluated: set[str]) -> Overlap:
    detector, checkpoint = str(record.get("detector", "?")), str(record.get("checkpoint", "?"))
    count = record.get("num_samples")
    samples = record.get("samples")
    if count is None and not samples:
        return Overlap(detector, checkpoint, None, (), "")  # an external checkpoint that lists none
    reason = ""
    if not isinstance(samples, list) or not all(isinstance(s, str) for s in samples):
        reason = "its sample list is missing or malformed"
    elif count != len(samples):
        reason = f"it counts {count} samples but lists {len(samples)}"
    elif record.get("samples_sha256") != samples_digest(samples):
        reason = "its samples_sha256 does not match its sample list"
    if reason:  # fail closed: an edited record cannot prove the evaluated samples are held out
        return Overlap(
            detector, checkpoint, count if isinstance(count, int) else None, tuple(sorted(evaluated)), reason
        )
    return Overlap(detector, checkpoint, count, tuple(sorted(evaluated & set(samples or ()))), "")


def check_training_overlap(
    pred: Table, evaluated_samples: Iterable[str], *, allow: bool, command: str
) -> list[dict[str, Any]]:
    """Refuse (``LT3DError``, one line) when a detector behind ``pred`` trained on any evaluated
    sample, unless ``allow``; returns what the report records: one dict per training record.
    """
    evaluated = set(evaluated_samples)
    found = [_overlap(r, evaluated) for r in training_records(pred)]
    bad = [o for o in found if o.overlapping]
    if bad and not allow:
        o = bad[0]
        trained = f"{o.num_train_samples} samples" if o.num_train_samples is not None else "an unknown sample set"
        why = (
            f"its training record was edited ({o.reason}), so held-out data cannot be shown"
            if o.reason
            else f"{len(o.overlapping)} of the {len(evaluated)} evaluated GT samples are among them"
        )
        more = f" (and {len(bad) - 1} more detector(s))" if len(bad) > 1 else ""
        raise LT3DError(
            f"{command}: detector {o.detector} (checkpoint {o.checkpoint}) was trained on {trained}; "
            f"{why}{more}. Evaluate on a split it never saw, or pass `allow_train_overlap=True` to score it "
            f"anyway (recorded in the report)"
        )
    return [o.to_dict() for o in found]

"""Validation of tables against the schema: every problem at once, one line each."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from lt3d.errors import LT3DError, summarise_items
from lt3d.tables.arrow import string_codes
from lt3d.tables.schema import (
    BOXES3D_OPTIONAL_REQUIRED,
    FINITE_COLUMNS,
    KNOWN_OPTIONAL_COLUMNS,
    LABELLED_KINDS,
    NO_INF_COLUMNS,
    ORDERED_PAIRS,
    POSITIVE_COLUMNS,
    REQUIRED_COLUMNS,
    UNIT_QUATERNION_TOL,
    UNIT_QUATERNIONS,
    TableKind,
)
from lt3d.taxonomy import Taxonomy

_MAX_ROWS_LISTED = 5


def _is_numeric(t: pa.DataType) -> bool:
    return bool(pa.types.is_integer(t) or pa.types.is_floating(t))


def _is_string(t: pa.DataType) -> bool:
    return bool(pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_dictionary(t))


def is_dictionary_of_strings(t: pa.DataType) -> bool:
    """A dictionary-encoded string column (``read_parquet(..., dictionary_strings=True)``)."""
    return bool(
        pa.types.is_dictionary(t) and (pa.types.is_string(t.value_type) or pa.types.is_large_string(t.value_type))
    )


def _rows_of(mask: np.ndarray, tokens: pa.ChunkedArray | None = None) -> str:
    """``3 row(s): 0 (sample s1), 4 (sample s2), 9 (sample s2)``: the offending rows, with their
    sample tokens when the table has them (a row number alone is hard to find in a JSON file).
    """
    where = np.flatnonzero(mask)
    shown = where[:_MAX_ROWS_LISTED]
    if tokens is not None:
        names = tokens.take(pa.array(shown)).to_pylist()
        rows = [f"{i} (sample {t})" for i, t in zip(shown, names)]
    else:
        rows = [str(i) for i in shown]
    more = f" (and {len(where) - len(shown)} more)" if len(where) > len(shown) else ""
    return f"{len(where)} row(s): {', '.join(rows)}{more}"


def coerce_columns(data: pa.Table, kind: TableKind, where: str, problems: list[str], *, gt: bool = False) -> pa.Table:
    """Cast required/known columns to their schema types; record missing or mistyped columns."""
    specs = {**KNOWN_OPTIONAL_COLUMNS[kind], **REQUIRED_COLUMNS[kind]}
    for name, target in specs.items():
        if name not in data.column_names:
            optional = name in KNOWN_OPTIONAL_COLUMNS[kind] or (gt and name in BOXES3D_OPTIONAL_REQUIRED)
            if not optional:
                problems.append(f"{where}: missing column '{name}' ({target})")
            continue
        current = data.schema.field(name).type
        if current == target or (pa.types.is_string(target) and is_dictionary_of_strings(current)):
            continue  # dictionary-encoded strings stay codes (they are written back as strings)
        ok = (_is_numeric(target) and _is_numeric(current)) or (_is_string(target) and _is_string(current))
        if current == pa.null():
            ok = True
        if not ok:
            problems.append(f"{where}: column '{name}' has type {current}, expected {target}")
            continue
        try:
            data = data.set_column(data.column_names.index(name), name, data.column(name).cast(target))
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
            problems.append(f"{where}: column '{name}' cannot be cast to {target} ({exc})")
    return data


def value_problems(data: pa.Table, kind: TableKind, where: str, taxonomy: Taxonomy | None) -> list[str]:
    """NaN/inf coordinates, infinite velocities, non-unit quaternions, inverted 2D boxes, non-positive
    sizes, NaN or infinite scores, infinite values in any other float column, unknown labels,
    duplicate camera rows.
    """
    problems: list[str] = []
    names = data.column_names
    tokens = (
        data.column("sample_token")
        if "sample_token" in names and _is_string(data.schema.field("sample_token").type)
        else None
    )

    def numeric(name: str) -> bool:
        return name in names and _is_numeric(data.schema.field(name).type)

    def _rows(mask: np.ndarray) -> str:
        return _rows_of(mask, tokens)

    values_of: dict[str, np.ndarray] = {}

    def column_values(name: str) -> np.ndarray:
        # In the column's own dtype (float32 stays float32: the checks need no float64 copy);
        # nulls come back as NaN. A chunk without nulls is viewed, not copied, and each column is
        # read once however many checks look at it.
        if name not in values_of:
            column = data.column(name)
            values_of[name] = (column.chunk(0) if column.num_chunks == 1 else column).to_numpy(zero_copy_only=False)
        return values_of[name]

    for name in FINITE_COLUMNS[kind]:
        if not numeric(name):
            continue
        values = column_values(name)
        bad = ~np.isfinite(values)
        if bad.any():
            problems.append(f"{where}: column '{name}' has NaN/inf in {_rows(bad)}")
    for name in POSITIVE_COLUMNS[kind]:
        if not numeric(name):
            continue
        values = column_values(name)
        bad = np.isfinite(values) & (values <= 0)
        if bad.any():
            problems.append(f"{where}: column '{name}' must be > 0; not so in {_rows(bad)}")
    for name in NO_INF_COLUMNS.get(kind, ()):
        if numeric(name):
            bad = np.isinf(column_values(name))
            if bad.any():
                problems.append(f"{where}: column '{name}' is infinite in {_rows(bad)} (NaN means unknown)")
    for quat in UNIT_QUATERNIONS.get(kind, ()):
        if all(numeric(c) for c in quat):
            q = np.stack([column_values(c).astype(np.float64) for c in quat], axis=1)
            norm = np.linalg.norm(q, axis=1)
            bad = np.isfinite(norm) & (np.abs(norm - 1.0) > UNIT_QUATERNION_TOL)
            if bad.any():
                problems.append(
                    f"{where}: quaternion ({', '.join(quat)}) is not unit length (zero or scaled) in {_rows(bad)}"
                )
    for low, high in ORDERED_PAIRS.get(kind, ()):
        if numeric(low) and numeric(high):
            lo, hi = (column_values(c) for c in (low, high))
            bad = hi < lo
            if bad.any():
                problems.append(f"{where}: inverted box ({high} < {low}) in {_rows(bad)}")
    if numeric("score") and kind in LABELLED_KINDS:
        scores = column_values("score")
        for bad, what in ((np.isnan(scores), "NaN"), (np.isinf(scores), "infinite")):
            if bad.any():
                problems.append(f"{where}: column 'score' is {what} in {_rows(bad)}")
    # Every other floating column (extras a user or a stage added included): NaN may mean unknown,
    # an infinity never does.
    checked = {*FINITE_COLUMNS[kind], *NO_INF_COLUMNS.get(kind, ()), "score"}
    for name in names:
        if name not in checked and pa.types.is_floating(data.schema.field(name).type):
            bad = np.isinf(column_values(name))
            if bad.any():
                problems.append(f"{where}: column '{name}' is infinite in {_rows(bad)}")
    if "sample_token" in names and data.column("sample_token").null_count:
        bad = pc.is_null(data.column("sample_token")).to_numpy(zero_copy_only=False)
        problems.append(f"{where}: column 'sample_token' is null in {_rows(bad)}")
    if taxonomy is not None and "label" in names and kind in LABELLED_KINDS:
        labels = data.column("label")
        bad = (
            string_codes(labels, taxonomy.classes) < 0
            if _is_string(labels.type)
            else ~pc.is_in(labels, value_set=pa.array(taxonomy.classes, pa.string()))
            .to_numpy(zero_copy_only=False)
            .astype(bool)
        )
        if bad.any():
            unknown = sorted({str(v) for v in pc.filter(labels, pa.array(bad)).to_pylist()})
            problems.append(
                f"{where}: labels not in taxonomy '{taxonomy.name}': {summarise_items(unknown)} in {_rows(bad)}"
            )
    if kind is TableKind.CAMERAS and {"sample_token", "camera"} <= set(names):
        keys = np.char.add(
            np.asarray(data.column("sample_token").to_pylist(), dtype=str),
            np.char.add("|", np.asarray(data.column("camera").to_pylist(), dtype=str)),
        )
        uniq, first, counts = np.unique(keys, return_index=True, return_counts=True)
        if (counts > 1).any():
            dups = [k.replace("|", " / ") for k in uniq[counts > 1]]
            problems.append(f"{where}: duplicate (sample_token, camera) rows: {summarise_items(dups)}")
    return problems


def validate_arrow(
    data: pa.Table, kind: TableKind, where: str, taxonomy: Taxonomy | None = None, *, gt: bool = False
) -> tuple[pa.Table, list[str]]:
    """Coerce and check one Arrow table; returns the coerced table and the list of problems."""
    problems: list[str] = []
    data = coerce_columns(data, kind, where, problems, gt=gt)
    problems.extend(value_problems(data, kind, where, taxonomy))
    return data, problems


def raise_if_problems(problems: list[str], what: str) -> None:
    if problems:
        raise LT3DError(f"{what}: {len(problems)} problem(s) found", problems)

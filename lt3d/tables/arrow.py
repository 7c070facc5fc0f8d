"""Arrow helpers below the ``Table`` type: decoding dictionary-encoded columns and looking strings up
by code. Used by ``table`` and ``validate`` alike (so neither imports the other for them).
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from lt3d.errors import LT3DError


def plain_strings(data: pa.Table) -> pa.Table:
    """``data`` with dictionary-encoded columns decoded to their value type (as they are written:
    files keep the schema's plain string columns).
    """
    for i, f in enumerate(data.schema):
        if pa.types.is_dictionary(f.type):
            data = data.set_column(i, f.name, data.column(i).cast(f.type.value_type))
    return data


def string_codes(column: pa.ChunkedArray, values: list[str] | tuple[str, ...]) -> np.ndarray:
    """(N,) int64 index of each row's string in ``values`` (-1 if absent or null). A dictionary-
    encoded column is looked up once per distinct value of each chunk, its rows by their codes.
    """
    value_set = pa.array(list(values), pa.string())
    if not pa.types.is_dictionary(column.type):
        codes: np.ndarray = (
            pc.fill_null(pc.index_in(column, value_set=value_set), -1).to_numpy(zero_copy_only=False).astype(np.int64)
        )
        return codes
    out = np.empty(len(column), np.int64)
    start = 0
    for chunk in column.chunks:
        stop = start + len(chunk)
        of_value = (
            pc.fill_null(pc.index_in(chunk.dictionary, value_set=value_set), -1)
            .to_numpy(zero_copy_only=False)
            .astype(np.int64)
        )
        if not len(of_value):
            out[start:stop] = -1
        else:
            # Null rows take code 0 here and -1 below; the indices stay int32, read without a copy.
            indices = chunk.indices if not chunk.null_count else pc.fill_null(chunk.indices, 0)
            np.take(of_value, indices.to_numpy(zero_copy_only=False), out=out[start:stop])
            if chunk.null_count:
                out[start:stop][np.asarray(chunk.is_null())] = -1
        start = stop
    return out


FRAME_KINDS = ("arrow", "pandas", "polars")


def optional_module(name: str, what: str) -> Any:
    """The optional extra ``name`` (pandas, polars), or an LT3DError saying that ``what`` needs it
    and how to install it.
    """
    try:
        return importlib.import_module(name)
    except ImportError:
        raise LT3DError(f"{what} needs {name} (pip install 'lt3d-fuse[{name}]')") from None


def as_frame(data: pa.Table, to: str = "arrow") -> Any:
    """``data`` as the frame a caller asked for: the Arrow table itself, or a pandas or polars
    DataFrame (each an optional extra; a missing one is an LT3DError naming the install).
    """
    if to == "arrow":
        return data
    if to not in FRAME_KINDS:
        raise LT3DError(f"to must be one of {', '.join(FRAME_KINDS)}, not {to!r}")
    module = optional_module(to, f"a {to} frame")
    return data.to_pandas() if to == "pandas" else module.from_arrow(data)

"""Relabelling a detection table into another taxonomy (``lt3d-fuse convert --to-taxonomy``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pyarrow as pa

from lt3d.errors import LT3DError
from lt3d.tables.table import Table, column_codes
from lt3d.taxonomy import Taxonomy, class_mapping, load_taxonomy


def relabel(table: Table, target: Taxonomy) -> tuple[Table, int]:
    """Rows of ``table`` relabelled by ``class_mapping`` into ``target``; rows of classes without a
    target class are dropped. Returns the new table (same samples) and the number dropped.
    """
    if table.taxonomy is None:
        raise LT3DError("the table names no taxonomy; pass `taxonomy` (that of its labels) when reading it")
    source = load_taxonomy(table.taxonomy)
    mapping = class_mapping(source, target)
    codes = column_codes(table, "label", source.classes)
    new_label = np.array([mapping.get(c) for c in source.classes] + [None], dtype=object)[codes]
    keep = np.array([v is not None for v in new_label])
    kept = table.filter(keep)
    data = kept.data.set_column(
        kept.data.column_names.index("label"), "label", pa.array(list(new_label[keep]), pa.string())
    )
    provenance = (*table.provenance, {"stage": "relabel", "from": source.name, "to": target.name})
    return replace(kept, data=data, taxonomy=target.name, provenance=provenance), int((~keep).sum())

"""Detection tables: the schema every lt3d component reads and writes."""

from lt3d.tables.io import read_boxes3d, read_parquet, refuse_overwriting_inputs, write_parquet
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import Table, table_from_columns

__all__ = [
    "Frame",
    "Table",
    "TableKind",
    "read_boxes3d",
    "read_parquet",
    "refuse_overwriting_inputs",
    "table_from_columns",
    "write_parquet",
]

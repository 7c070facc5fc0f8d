"""Detection tables: the schema every lt3d component reads and writes.

Parquet is read and written here; every other format (nuScenes JSON, AV2, COCO, 2D text, mmdet3d
results) goes through ``lt3d.convert.formats`` (``read_table``, ``write_table``, ``read_boxes3d``).
"""

from lt3d.tables.io import read_parquet, write_parquet
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import Table, table_from_columns

__all__ = [
    "Frame",
    "Table",
    "TableKind",
    "read_parquet",
    "table_from_columns",
    "write_parquet",
]

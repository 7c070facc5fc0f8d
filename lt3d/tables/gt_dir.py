"""The GT_DIR layout every command reads: ``gt.parquet`` (Boxes3D), ``frames.parquet``,
optional ``cameras.parquet``, ``bike_racks.parquet`` (Boxes3D of nuScenes bicycle racks) and
``gt2d.parquet`` (Boxes2D without score: the GT projected into the cameras, ``lt3d.data.gt2d``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import cast

import pyarrow as pa

from lt3d.errors import LT3DError
from lt3d.tables.io import read_parquet, write_parquet
from lt3d.tables.roi import ROI_FILE
from lt3d.tables.schema import TableKind
from lt3d.tables.table import Table

GT_FILE, FRAMES_FILE, CAMERAS_FILE, RACKS_FILE = "gt.parquet", "frames.parquet", "cameras.parquet", "bike_racks.parquet"
GT2D_FILE = "gt2d.parquet"


@dataclass(frozen=True)
class GTDir:
    """A GT_DIR's tables; ``gt`` is None only in a 2D-only folder (cameras and gt2d, for eval2d)."""

    gt: Table | None
    frames: Table | None
    cameras: Table | None = None
    bike_racks: Table | None = None
    gt2d: Table | None = None
    # AV2: each log's drivable-area polygons (lt3d.tables.roi, roi.parquet), for ROI pruning
    roi: pa.Table | None = None

    def table(self, name: str) -> Table:
        """The folder's table ``name`` (``gt``, ``frames``, ``cameras``, ``bike_racks``, ``gt2d``);
        one it does not hold is named in one line.
        """
        table = getattr(self, name)
        if table is None:
            raise LT3DError(f"the GT folder holds no {name} table ({name}.parquet)")
        return cast(Table, table)

    def __repr__(self) -> str:
        """One line: what the folder holds, by table (a notebook shows this, not 5 table previews)."""
        parts = []
        if self.gt is not None:
            frame = self.gt.frame.value if self.gt.frame else "frame ?"
            parts.append(
                f"gt: {len(self.gt):,} boxes in {len(self.gt.sample_list()):,} samples "
                f"({self.gt.taxonomy or 'taxonomy ?'}, {frame})"
            )
        for name in ("frames", "cameras", "bike_racks", "gt2d"):
            table = getattr(self, name)
            if table is not None:
                parts.append(f"{name}: {len(table):,} rows")
        if self.roi is not None:
            parts.append(f"roi: {len(set(self.roi.column('log_id').to_pylist()))} log(s)")
        return f"GTDir({'; '.join(parts) or 'empty'})"


def read_gt_dir(path: str | Path, *, two_d_only: bool = False) -> GTDir:
    """Read a GT_DIR. ``frames.parquet`` is required for global-frame GT. With ``two_d_only``
    (2D evaluation) a folder of ``cameras.parquet`` and ``gt2d.parquet`` alone is enough.
    """
    path = Path(path)
    if not path.is_dir():
        expected = f"{CAMERAS_FILE} and {GT2D_FILE}" if two_d_only else f"{GT_FILE} and {FRAMES_FILE}"
        raise LT3DError(f"{path}: not a GT folder (expected {expected} inside)")
    if two_d_only and not (path / GT_FILE).is_file():
        missing = [name for name in (CAMERAS_FILE, GT2D_FILE) if not (path / name).is_file()]
        if missing:
            raise LT3DError(
                f"{path}: a 2D GT folder needs {CAMERAS_FILE} and {GT2D_FILE}; missing {', '.join(missing)}"
            )
        return GTDir(
            gt=None,
            frames=None,
            cameras=read_parquet(path / CAMERAS_FILE, TableKind.CAMERAS),
            gt2d=read_parquet(path / GT2D_FILE, TableKind.BOXES2D),
        )
    if not (path / GT_FILE).is_file():
        raise LT3DError(f"{path}: missing {GT_FILE}")
    gt = read_parquet(path / GT_FILE, TableKind.BOXES3D)
    frames = read_parquet(path / FRAMES_FILE, TableKind.FRAMES) if (path / FRAMES_FILE).is_file() else None
    if frames is None and (gt.frame is None or gt.frame.value == "global"):
        raise LT3DError(f"{path}: missing {FRAMES_FILE} (ego poses are needed for global-frame GT)")
    cameras = read_parquet(path / CAMERAS_FILE, TableKind.CAMERAS) if (path / CAMERAS_FILE).is_file() else None
    racks = read_parquet(path / RACKS_FILE, TableKind.BOXES3D) if (path / RACKS_FILE).is_file() else None
    gt2d = read_parquet(path / GT2D_FILE, TableKind.BOXES2D) if (path / GT2D_FILE).is_file() else None
    roi = None
    if (path / ROI_FILE).is_file():
        import pyarrow.parquet as pq

        from lt3d.tables.roi import polygons_from_table

        try:
            roi = pq.read_table(path / ROI_FILE)
        except (OSError, pa.ArrowException) as exc:
            raise LT3DError(f"{path / ROI_FILE}: not a readable Parquet file ({str(exc).splitlines()[0]})") from None
        polygons_from_table(roi, str(path / ROI_FILE))  # its columns checked here, before any work
    return GTDir(gt=gt, frames=frames, cameras=cameras, bike_racks=racks, gt2d=gt2d, roi=roi)


def write_gt_dir(out: str | Path, gt_dir: GTDir) -> list[Path]:
    out = Path(out)
    written = []
    for name, table in (
        (GT_FILE, gt_dir.gt),
        (FRAMES_FILE, gt_dir.frames),
        (CAMERAS_FILE, gt_dir.cameras),
        (RACKS_FILE, gt_dir.bike_racks),
        (GT2D_FILE, gt_dir.gt2d),
    ):
        if table is not None:
            write_parquet(table, out / name)
            written.append(out / name)
    if gt_dir.roi is not None:
        import pyarrow.parquet as pq

        from lt3d.files import atomic_write_bytes

        atomic_write_bytes(out / ROI_FILE, lambda tmp: pq.write_table(gt_dir.roi, tmp))
        written.append(out / ROI_FILE)
    return written


def as_gt_dir(gt: Table | GTDir | None, where: str, **tables: Table | pa.Table | None) -> GTDir:
    """The ground truth a function was given, as one ``GTDir``: ``gt`` itself when it is one (a
    folder's tables travel together), else ``gt`` with the ``tables`` given beside it (``frames``,
    ``bike_racks``, ``gt2d``, ``roi``). A GTDir given with one of its tables passed again is
    refused: which of the two was meant cannot be told.
    """
    if isinstance(gt, GTDir):
        again = [name for name, table in tables.items() if table is not None]
        if again:
            raise LT3DError(
                f"{where}: `gt` is a GTDir, which holds its own {', '.join(again)}; pass "
                f"`{again[0]}` only beside a GT table"
            )
        return gt
    return GTDir(gt=gt, **{"frames": None, **tables})

"""The detection-table contract: column names, Arrow types and table kinds.

Column tuples are defined once here and imported wherever tables are read or written.
"""

from __future__ import annotations

from enum import Enum, unique
from typing import Final

import pyarrow as pa


@unique
class TableKind(str, Enum):
    """What one row of a table is."""

    BOXES3D = "boxes3d"  # a 3D box: detection or ground truth
    BOXES2D = "boxes2d"  # an image-plane detection
    FRAMES = "frames"  # a sample (keyframe) with its ego pose
    CAMERAS = "cameras"  # a sample x camera with intrinsics and camera-to-global pose


@unique
class Frame(str, Enum):
    """Coordinate frame of a Boxes3D table."""

    GLOBAL = "global"  # nuScenes map frame
    EGO = "ego"  # the ego vehicle at the sample's timestamp (AV2)


CENTER_COLS: Final = ("x", "y", "z")
SIZE_COLS: Final = ("length", "width", "height")
VELOCITY_COLS: Final = ("vx", "vy")
QUAT_WXYZ_COLS: Final = ("qw", "qx", "qy", "qz")
BOX2D_COLS: Final = ("x1", "y1", "x2", "y2")
EGO_POSE_COLS: Final = ("ego_x", "ego_y", "ego_z", "ego_qw", "ego_qx", "ego_qy", "ego_qz")
CAM_INTRINSIC_COLS: Final = ("fx", "fy", "cx", "cy")
CAM_POSE_COLS: Final = ("tx", "ty", "tz", "qw", "qx", "qy", "qz")

# Required columns per kind, with their Arrow types. Extra columns are allowed and preserved.
BOXES3D_REQUIRED: Final[dict[str, pa.DataType]] = {
    "sample_token": pa.string(),
    "label": pa.string(),
    "score": pa.float32(),
    "x": pa.float64(),
    "y": pa.float64(),
    "z": pa.float64(),
    "length": pa.float32(),
    "width": pa.float32(),
    "height": pa.float32(),
    "yaw": pa.float32(),
    "vx": pa.float32(),
    "vy": pa.float32(),
}
# Ground truth may omit the score.
BOXES3D_OPTIONAL_REQUIRED: Final = ("score",)
BOXES3D_KNOWN_OPTIONAL: Final[dict[str, pa.DataType]] = {
    "attribute": pa.string(),
    "camera": pa.string(),
    "num_lidar_pts": pa.int32(),
    "num_radar_pts": pa.int32(),
    "instance": pa.string(),
    # Full rotation, kept so that a nuScenes/AV2 round trip is lossless even for pitched boxes.
    "qw": pa.float64(),
    "qx": pa.float64(),
    "qy": pa.float64(),
    "qz": pa.float64(),
}
BOXES2D_REQUIRED: Final[dict[str, pa.DataType]] = {
    "sample_token": pa.string(),
    "camera": pa.string(),
    "label": pa.string(),
    "score": pa.float32(),
    "x1": pa.float32(),
    "y1": pa.float32(),
    "x2": pa.float32(),
    "y2": pa.float32(),
}
FRAMES_REQUIRED: Final[dict[str, pa.DataType]] = {
    "sample_token": pa.string(),
    "scene": pa.string(),
    "timestamp_us": pa.int64(),
    **{c: pa.float64() for c in EGO_POSE_COLS},
}
CAMERAS_REQUIRED: Final[dict[str, pa.DataType]] = {
    "sample_token": pa.string(),
    "camera": pa.string(),
    "width": pa.int32(),
    "height": pa.int32(),
    **{c: pa.float64() for c in CAM_INTRINSIC_COLS},
    **{c: pa.float64() for c in CAM_POSE_COLS},
}
CAMERAS_KNOWN_OPTIONAL: Final[dict[str, pa.DataType]] = {"image_path": pa.string()}

REQUIRED_COLUMNS: Final[dict[TableKind, dict[str, pa.DataType]]] = {
    TableKind.BOXES3D: BOXES3D_REQUIRED,
    TableKind.BOXES2D: BOXES2D_REQUIRED,
    TableKind.FRAMES: FRAMES_REQUIRED,
    TableKind.CAMERAS: CAMERAS_REQUIRED,
}
KNOWN_OPTIONAL_COLUMNS: Final[dict[TableKind, dict[str, pa.DataType]]] = {
    TableKind.BOXES3D: BOXES3D_KNOWN_OPTIONAL,
    TableKind.BOXES2D: {},
    TableKind.FRAMES: {},
    TableKind.CAMERAS: CAMERAS_KNOWN_OPTIONAL,
}
# Columns that must be finite (NaN/inf is an error); velocity may be NaN (unknown).
FINITE_COLUMNS: Final[dict[TableKind, tuple[str, ...]]] = {
    TableKind.BOXES3D: CENTER_COLS + SIZE_COLS + ("yaw",),
    TableKind.BOXES2D: BOX2D_COLS,
    TableKind.FRAMES: EGO_POSE_COLS,
    TableKind.CAMERAS: CAM_INTRINSIC_COLS + CAM_POSE_COLS,
}
POSITIVE_COLUMNS: Final[dict[TableKind, tuple[str, ...]]] = {
    TableKind.BOXES3D: SIZE_COLS,
    TableKind.BOXES2D: (),
    TableKind.FRAMES: (),
    TableKind.CAMERAS: ("width", "height", "fx", "fy"),
}
# Velocity may be NaN (unknown) but never infinite.
NO_INF_COLUMNS: Final[dict[TableKind, tuple[str, ...]]] = {TableKind.BOXES3D: VELOCITY_COLS}
# Quaternions (w, x, y, z) that must have unit length when present: a zero or scaled one would
# silently become some other rotation.
UNIT_QUATERNIONS: Final[dict[TableKind, tuple[tuple[str, ...], ...]]] = {
    TableKind.BOXES3D: (QUAT_WXYZ_COLS,),
    TableKind.FRAMES: (EGO_POSE_COLS[3:],),
    TableKind.CAMERAS: (CAM_POSE_COLS[3:],),
}
UNIT_QUATERNION_TOL: Final = 1e-3
# (low, high) column pairs that must not be inverted.
ORDERED_PAIRS: Final[dict[TableKind, tuple[tuple[str, str], ...]]] = {TableKind.BOXES2D: (("x1", "x2"), ("y1", "y2"))}
LABELLED_KINDS: Final = (TableKind.BOXES3D, TableKind.BOXES2D)


def infer_kind(columns: list[str], where: str) -> TableKind:
    """The kind of a plain table (no lt3d metadata) from its columns: the one kind whose required
    columns it has (a Boxes3D score may be absent, as in ground truth).

    Raises:
        LT3DError: no kind fits (names the closest and what it lacks) or several do.
    """
    from lt3d.errors import LT3DError

    have = set(columns)
    missing = {
        kind: [c for c in req if c not in have and not (kind is TableKind.BOXES3D and c == "score")]
        for kind, req in REQUIRED_COLUMNS.items()
    }
    fits = [kind for kind, lacks in missing.items() if not lacks]
    if len(fits) == 1:
        return fits[0]
    if fits:
        raise LT3DError(
            f"{where}: has no lt3d metadata and its columns fit several kinds "
            f"({', '.join(k.value for k in fits)}); pass `kind`"
        )
    closest = min(missing, key=lambda k: len(missing[k]) / len(REQUIRED_COLUMNS[k]))
    raise LT3DError(
        f"{where}: has no lt3d metadata and its columns fit no table kind (closest: {closest.value}, "
        f"which lacks {', '.join(missing[closest])})"
    )


# Parquet key-value metadata keys.
META_KIND: Final = b"lt3d.kind"
META_FRAME: Final = b"lt3d.frame"
META_TAXONOMY: Final = b"lt3d.taxonomy"
META_PROVENANCE: Final = b"lt3d.provenance"
META_SAMPLES: Final = b"lt3d.samples"  # every sample the table covers, also those with no rows
META_EXTRA: Final = b"lt3d.extra"  # free-form JSON (e.g. the nuScenes results "meta" block)

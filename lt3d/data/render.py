"""``render``: a bird's-eye view of a sample's LiDAR with GT and predicted boxes, and its camera
images with the boxes projected: the picture users want when a number looks odd.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from lt3d.cameras.projection import BOX_EDGES
from lt3d.cameras.rig import box_arrays
from lt3d.data.nuscenes import CameraRecord, NuScenesDataset
from lt3d.errors import LT3DError
from lt3d.geometry import box_corners, quat_to_yaw
from lt3d.tables.schema import Frame
from lt3d.tables.table import Table

if TYPE_CHECKING:
    from lt3d.plotting import PlotStyle

BEV_RANGE_M = 60.0
NEAR_M = 0.1


def _colour(i: int) -> tuple[float, float, float]:
    import matplotlib

    return matplotlib.colormaps["tab20"](i % 20)[:3]


def _boxes_of(table: Table | None, token: str, score_min: float | None) -> Table | None:
    """The rows of one sample, and with a score above ``score_min`` when given."""
    if table is None:
        return None
    keep = table.col("sample_token").astype(str) == token
    if score_min is not None and table.has("score"):
        keep &= table.col("score").astype(np.float64) >= score_min
    return table.filter(keep)


@dataclass(frozen=True)
class SampleView:
    """What ``render`` draws of one sample, whatever the dataset.

    Attributes:
        token: the sample token.
        frame: the frame box tables must be in (global for nuScenes and mmdet3d infos, ego for AV2).
        ego_points: (N,3) LiDAR points in the ego frame, m.
        frame2ego: (4,4) the boxes' frame -> ego (identity for AV2).
        cameras: camera records (channel, image path, intrinsic, camera -> ``frame`` pose).
        source: what was read, for the title.
    """

    token: str
    frame: Frame
    ego_points: np.ndarray
    frame2ego: np.ndarray
    cameras: list[CameraRecord]
    source: str


def view_from_nuscenes(ds: NuScenesDataset, sample_token: str, nsweeps: int = 1) -> SampleView:
    if ds.sample(sample_token) < 0:
        raise LT3DError(f"sample {sample_token} is not in {ds.dataroot} ({ds.version})")
    points = ds.lidar_points(sample_token, nsweeps)
    key = int(ds.keyframe["LIDAR_TOP"][ds.sample(sample_token)])
    lidar2global = ds.sd_pose_global(key)
    global2ego = np.linalg.inv(ds.ego_pose[ds.sd_ego[key]])
    lidar2ego = global2ego @ lidar2global
    return SampleView(
        sample_token,
        Frame.GLOBAL,
        points[:, :3] @ lidar2ego[:3, :3].T + lidar2ego[:3, 3],
        global2ego,
        ds.cameras(sample_token),
        str(ds.dataroot),
    )


def _records(cameras: Table, token: str) -> list[CameraRecord]:
    from lt3d.geometry import quat_to_matrix

    rows = cameras.filter(cameras.col("sample_token").astype(str) == token)
    out = []
    paths = rows.data.column("image_path").to_pylist() if rows.has("image_path") else [None] * len(rows)
    for i in range(len(rows)):
        pose = np.eye(4)
        pose[:3, :3] = quat_to_matrix(np.array([[rows.col(c)[i] for c in ("qw", "qx", "qy", "qz")]], dtype=np.float64))[
            0
        ]
        pose[:3, 3] = [rows.col(c)[i] for c in ("tx", "ty", "tz")]
        fx, fy, cx, cy = (float(rows.col(c)[i]) for c in ("fx", "fy", "cx", "cy"))
        out.append(
            CameraRecord(
                str(rows.data.column("camera")[i]),
                Path(str(paths[i])) if paths[i] else Path(""),
                np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]),
                pose,
                int(rows.col("width")[i]),
                int(rows.col("height")[i]),
            )
        )
    return out


def view_from_infos(infos: str | Path, sample_token: str) -> SampleView:
    """A sample of an mmdet3d infos file (``.pkl`` or JSON): its LiDAR file and camera images."""
    from lt3d.data.mmdet3d_infos import infos_file, infos_tables, load_infos_document

    infos = Path(infos)
    doc = load_infos_document(infos)
    info = next((i for i in doc["data_list"] if i.get("token") == sample_token), None)
    if info is None:
        raise LT3DError(f"sample {sample_token} is not in {infos}")
    path = infos_file(infos.parent, info["lidar_points"]["lidar_path"], "LIDAR_TOP")
    try:
        points = np.fromfile(path, dtype=np.float32).reshape(-1, int(info["lidar_points"].get("num_pts_feats", 5)))
    except (OSError, ValueError) as exc:
        raise LT3DError(f"{path}: not a readable point cloud ({exc})") from None
    lidar2ego = np.asarray(info["lidar_points"]["lidar2ego"], dtype=np.float64)
    global2ego = np.linalg.inv(np.asarray(info["ego2global"], dtype=np.float64))
    cameras = infos_tables({**doc, "data_list": [info]}, infos).cameras
    if cameras is None:
        raise LT3DError(f"{infos}: sample {sample_token} has no camera records")
    return SampleView(
        sample_token,
        Frame.GLOBAL,
        points[:, :3] @ lidar2ego[:3, :3].T + lidar2ego[:3, 3],
        global2ego,
        _records(cameras, sample_token),
        str(infos),
    )


def view_from_av2(root: str | Path, split: str, sample_token: str) -> SampleView:
    """A sweep of an AV2 sensor log (``{log_id}:{timestamp_ns}``): ego-frame points and boxes; the
    cameras' calibration when the log has it (AV2 images are taken at other times than the sweep,
    so the panels name the cameras but draw no image).
    """
    from lt3d.data.av2 import AV2Dataset

    ds = AV2Dataset(root, split)
    points = ds.lidar_points(sample_token)
    log_id = sample_token.rpartition(":")[0]
    cameras = ds.gt_tables([log_id]).cameras
    return SampleView(
        sample_token,
        Frame.EGO,
        points[:, :3].astype(np.float64),
        np.eye(4),
        _records(cameras, sample_token) if cameras is not None else [],
        f"{root} ({split})",
    )


def check_frame(tables: list[tuple[str, Table | None]], frame: Frame, command: str) -> None:
    """Tables drawn on a dataset must be in its frame (global for nuScenes-format data and mmdet3d
    infos, ego for AV2): a table declared in another frame would be drawn off by the ego pose.
    """
    for name, table in tables:
        if table is not None and table.frame is not None and table.frame is not frame:
            raise LT3DError(
                f"{command}: the {name} table is in the {table.frame.value} frame, but this dataset's "
                f"sensors are in the {frame.value} frame"
            )


LABEL_GAP_M = 6.0  # BEV labels closer than this (x) / half of it (y) to a drawn one are left out

# One line style per prediction table (GT is solid), so several tables stay apart in one picture.
PRED_STYLES = ("--", ":", "-.", (0, (5, 1, 1, 1)), (0, (1, 3)))


def render_sample(
    ds: NuScenesDataset | SampleView,
    sample_token: str,
    out_path: str | Path,
    gt: Table | None = None,
    preds: list[tuple[str, Table]] | None = None,
    nsweeps: int = 1,
    score_min: float = 0.3,
    camera: str | None = None,
    plot_style: PlotStyle | None = None,
) -> Path:
    """Write a figure: BEV (ego-centred, x forward up) on the left, camera images with boxes on the right.

    Args:
        ds: a nuScenes-format dataset, or a ``SampleView`` built by ``view_from_*`` (mmdet3d
            infos, AV2 logs).
        sample_token: the sample to draw.
        out_path: the figure's file.
        gt: Boxes3D ground truth in the view's frame, e.g. GT_DIR/gt.parquet.
        preds: (name, Boxes3D) prediction tables, each in its own line style, with labels and scores.
        nsweeps: LiDAR sweeps drawn in the BEV panel.
        score_min: predictions below this score are not drawn.
        camera: draw only this camera (default: up to six in a grid; cameras without an image,
            as AV2's sweeps have, are left out rather than drawn as empty panels).
        plot_style: a ``lt3d.plotting.PlotStyle`` (format, dpi); default png at 150 dpi. The file's
            extension follows the format.
    """
    view = ds if isinstance(ds, SampleView) else view_from_nuscenes(ds, sample_token, nsweeps)
    check_frame([("GT", gt), *(preds or [])], view.frame, "render")
    from lt3d.plotting import DEFAULT_STYLE, pyplot, save_figure
    from lt3d.taxonomy import load_taxonomy

    plt = pyplot()
    frame2ego = view.frame2ego
    ego_pts = view.ego_points
    cams = [c for c in view.cameras if (camera is None or c.channel == camera) and _has_image(c)]
    layers: list[tuple[str, Table | None, Any]] = [("GT", _boxes_of(gt, sample_token, None), "-")]
    layers += [
        (n, _boxes_of(t, sample_token, score_min), PRED_STYLES[i % len(PRED_STYLES)])
        for i, (n, t) in enumerate(preds or [])
    ]
    tax_name = next((t.taxonomy for _, t, _ in layers if t is not None and t.taxonomy), "nuscenes-lt3d")
    try:
        classes = list(load_taxonomy(tax_name).classes)
    except LT3DError:
        classes = []
    cams = cams[:6]
    columns = min(3, len(cams))
    fig = plt.figure(figsize=(8 + 4 * columns, 8))
    grid = fig.add_gridspec(2, 1 + columns, width_ratios=[2.2, *([1] * columns)])
    ax = fig.add_subplot(grid[:, 0])
    keep = np.abs(ego_pts[:, :2]).max(axis=1) < BEV_RANGE_M
    # Points in light grey under the boxes: the boxes' class colours are what the picture is about.
    ax.scatter(
        -ego_pts[keep, 1],
        ego_pts[keep, 0],
        s=0.2,
        c=np.clip(ego_pts[keep, 2], -0.5, 3),
        cmap="Greys",
        vmin=-6,
        vmax=8,
        zorder=1,
        rasterized=True,
    )
    placed: list[tuple[float, float]] = []  # label positions so far: a label near another is left out
    class_colours, table_handles = {}, []
    frame_yaw = np.arctan2(frame2ego[1, 0], frame2ego[0, 0])
    for name, table, style in layers:
        if table is None:
            continue
        table_handles.append(plt.Line2D([], [], color="k", linestyle=style, label=f"{name} ({len(table)})"))
        if len(table) == 0:
            continue
        center, lwh, quat = box_arrays(table)
        ego_center = center @ frame2ego[:3, :3].T + frame2ego[:3, 3]
        corners = box_corners(ego_center, lwh, quat_to_yaw(quat) + frame_yaw)
        labels = table.col("label").astype(str)
        for i in range(len(table)):
            colour = _colour(classes.index(labels[i]) if labels[i] in classes else 19)
            ring = corners[i, [0, 1, 5, 4, 0], :2]
            ax.plot(
                -ring[:, 1],
                ring[:, 0],
                linestyle=style,
                color=colour,
                linewidth=1.4 if name == "GT" else 0.9,
                alpha=0.9,
                zorder=3 if name == "GT" else 4,
            )
            class_colours[labels[i]] = colour
            at = (-ego_center[i, 1], ego_center[i, 0])
            inside = np.abs(ego_center[i, :2]).max() < BEV_RANGE_M * 0.97
            crowded = any(abs(at[0] - x) < LABEL_GAP_M and abs(at[1] - y) < LABEL_GAP_M / 2 for x, y in placed)
            if name != "GT" and table.has("score") and inside and not crowded:
                ax.text(
                    *at, f"{labels[i]} {table.col('score')[i]:.2f}", fontsize=5, color=colour, clip_on=True, zorder=5
                )
                placed.append(at)
    ax.set(
        xlim=(-BEV_RANGE_M, BEV_RANGE_M),
        ylim=(-BEV_RANGE_M, BEV_RANGE_M),
        aspect="equal",
        xlabel="-y, ego frame (m, left of the vehicle is negative)",
        ylabel="x, ego frame (m, forward)",
    )
    ax.set_title(f"LiDAR bird's-eye view of sample\n{sample_token}", fontsize=9)
    first = ax.legend(handles=table_handles, fontsize=7, loc="upper left", title="tables", title_fontsize=7)
    ax.add_artist(first)
    ax.legend(
        handles=[plt.Line2D([], [], color=c, label=n) for n, c in sorted(class_colours.items())],
        fontsize=6,
        loc="lower left",
        ncol=2,
        title="classes",
        title_fontsize=6,
    )
    for k, cam in enumerate(cams):
        cax = fig.add_subplot(grid[k // columns, 1 + k % columns])
        image = cv2.imread(str(cam.image_path))
        if image is None:
            cax.set_title(f"{cam.channel}: unreadable image", fontsize=8)
            cax.axis("off")
            continue
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        _draw_projected(image, layers, cam, classes)
        cax.imshow(image)
        cax.set_title(cam.channel, fontsize=8)
        cax.axis("off")
    if not cams:
        fig.text(
            0.72,
            0.5,
            "no camera image for this sample\n(AV2 sweeps: images are taken at other times)",
            ha="center",
            va="center",
            fontsize=9,
            color="0.4",
        )
    return save_figure(fig, Path(out_path), plot_style or DEFAULT_STYLE)


def _has_image(cam: CameraRecord) -> bool:
    path = str(cam.image_path)
    return path not in ("", ".", "None") and Path(path).is_file()


def _draw_projected(
    image: np.ndarray, layers: list[tuple[str, Table | None, Any]], cam: CameraRecord, classes: list[str]
) -> None:
    rot, trans = cam.cam2global[:3, :3], cam.cam2global[:3, 3]
    for name, table, _style in layers:
        if table is None or len(table) == 0:
            continue
        center, lwh, quat = box_arrays(table)
        corners = box_corners(center, lwh, quat_to_yaw(quat))
        cam_pts = (corners - trans) @ rot
        labels = table.col("label").astype(str)
        for i in range(len(table)):
            if (cam_pts[i, :, 2] < NEAR_M).all():
                continue
            colour = tuple(int(255 * v) for v in _colour(classes.index(labels[i]) if labels[i] in classes else 19))
            thickness = 2 if name == "GT" else 1
            for a, b in BOX_EDGES:
                pa, pb = cam_pts[i, a], cam_pts[i, b]
                if pa[2] < NEAR_M and pb[2] < NEAR_M:
                    continue
                if pa[2] < NEAR_M or pb[2] < NEAR_M:  # clip the edge at the near plane
                    t = (NEAR_M - pa[2]) / (pb[2] - pa[2])
                    cut = pa + t * (pb - pa)
                    pa, pb = (cut, pb) if pa[2] < NEAR_M else (pa, cut)
                uv = np.stack([pa, pb]) @ cam.intrinsic.T
                uv = uv[:, :2] / uv[:, 2:]
                if np.abs(uv).max() > 1e5:
                    continue
                cv2.line(image, tuple(int(v) for v in uv[0]), tuple(int(v) for v in uv[1]), colour, thickness)

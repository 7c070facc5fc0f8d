"""``render``: a bird's-eye view of a sample's LiDAR with GT and predicted boxes, and its camera
images with the boxes projected: the picture users want when a number looks odd."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from lt3d.data.nuscenes import NuScenesDataset
from lt3d.fusion.cameras import box_arrays
from lt3d.fusion.projection import BOX_EDGES
from lt3d.geometry import box_corners, quat_to_yaw
from lt3d.errors import LT3DError
from lt3d.tables.schema import Frame
from lt3d.tables.table import Table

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


def check_global_frame(tables: list[tuple[str, Table | None]], command: str) -> None:
    """A nuScenes-format dataroot places LiDAR and cameras in the global frame; a table declared in
    another frame would be drawn (or projected) off by the ego pose: refused."""
    for name, table in tables:
        if table is not None and table.frame is not None and table.frame is not Frame.GLOBAL:
            raise LT3DError(f"{command}: the {name} table is in the {table.frame.value} frame, but a nuScenes-format "
                            "dataroot's sensors are in the global frame")


def render_sample(ds: NuScenesDataset, sample_token: str, out_path: str | Path, gt: Table | None = None,
                  preds: list[tuple[str, Table]] | None = None, nsweeps: int = 1, score_min: float = 0.3,
                  camera: str | None = None) -> Path:
    """Write a PNG: BEV (ego-centred, x forward up) on the left, camera images with boxes on the right.

    Args:
        ds: the dataset.
        sample_token: the sample to draw.
        gt: Boxes3D ground truth (global frame), e.g. GT_DIR/gt.parquet.
        preds: (name, Boxes3D) prediction tables, drawn dashed with labels and scores.
        score_min: predictions below this score are not drawn.
        camera: draw only this camera (default: all six in a grid).
    """
    check_global_frame([("GT", gt), *(preds or [])], "render")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lt3d.tables.io import atomic_write_bytes
    from lt3d.taxonomy import load_taxonomy

    points = ds.lidar_points(sample_token, nsweeps)
    key = int(ds.keyframe["LIDAR_TOP"][ds.sample(sample_token)])
    lidar2global = ds.sd_pose_global(key)
    ego2global = ds.ego_pose[ds.sd_ego[key]]
    global2ego = np.linalg.inv(ego2global)
    ego_pts = points[:, :3] @ (global2ego @ lidar2global)[:3, :3].T + (global2ego @ lidar2global)[:3, 3]
    cams = ds.cameras(sample_token)
    if camera is not None:
        cams = [c for c in cams if c.channel == camera]
    layers = [("GT", _boxes_of(gt, sample_token, None), "-")]
    layers += [(n, _boxes_of(t, sample_token, score_min), "--") for n, t in preds or []]
    classes = list(load_taxonomy("nuscenes-lt3d").classes)
    fig = plt.figure(figsize=(18, 8))
    grid = fig.add_gridspec(2, 4, width_ratios=[2.2, 1, 1, 1])
    ax = fig.add_subplot(grid[:, 0])
    keep = np.abs(ego_pts[:, :2]).max(axis=1) < BEV_RANGE_M
    ax.scatter(-ego_pts[keep, 1], ego_pts[keep, 0], s=0.3, c=np.clip(ego_pts[keep, 2], -0.5, 3), cmap="viridis",
               zorder=3)
    legend = {}
    for name, table, style in layers:
        if table is None or len(table) == 0:
            continue
        center, lwh, quat = box_arrays(table)
        ego_center = center @ global2ego[:3, :3].T + global2ego[:3, 3]
        yaw = quat_to_yaw(quat) - np.arctan2(ego2global[1, 0], ego2global[0, 0])
        corners = box_corners(ego_center, lwh, yaw)
        labels = table.col("label").astype(str)
        for i in range(len(table)):
            colour = _colour(classes.index(labels[i]) if labels[i] in classes else 19)
            ring = corners[i, [0, 1, 5, 4, 0], :2]
            ax.plot(-ring[:, 1], ring[:, 0], style, color=colour, linewidth=0.9, alpha=0.8)
            legend[labels[i]] = colour
            if name != "GT" and table.has("score"):
                ax.text(-ego_center[i, 1], ego_center[i, 0], f"{labels[i][:8]} {table.col('score')[i]:.2f}",
                        fontsize=5, color=colour)
    ax.set(xlim=(-BEV_RANGE_M, BEV_RANGE_M), ylim=(-BEV_RANGE_M, BEV_RANGE_M), aspect="equal",
           title=f"{sample_token[:12]}: LiDAR BEV (ego frame, x up); solid: GT"
           + (f", dashed: {', '.join(n for n, *_ in layers[1:])}" if len(layers) > 1 else ""))
    ax.legend(handles=[plt.Line2D([], [], color=c, label=n) for n, c in sorted(legend.items())], fontsize=6,
              loc="lower left", ncol=2)
    for k, cam in enumerate(cams[:6]):
        cax = fig.add_subplot(grid[k // 3, 1 + k % 3])
        image = cv2.imread(str(cam.image_path))
        if image is None:
            cax.set_title(f"{cam.channel}: image missing")
            continue
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        _draw_projected(image, layers, cam, classes)
        cax.imshow(image)
        cax.set_title(cam.channel, fontsize=8)
        cax.axis("off")
    out = Path(out_path)
    atomic_write_bytes(out, lambda tmp: fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight"))
    plt.close(fig)
    return out


def _draw_projected(image: np.ndarray, layers, cam, classes) -> None:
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

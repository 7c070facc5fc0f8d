"""Pillar feature net, SECOND-style 2D backbone and an FPN-style neck (pure torch, CPU-friendly)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from lt3d.detectors.models.norm import SyncBatchNorm1d, SyncBatchNorm2d
from lt3d.detectors.ops.pillars import PillarGrid, pillar_point_features, pillarise

POINT_FEATURES = 10  # see pillar_point_features


@dataclass(frozen=True)
class BackboneConfig:
    """Sizes of the BEV encoder.

    Attributes:
        pillar_channels: channels of the learned per-point feature, max-pooled per pillar.
        channels: output channels of each SECOND stage.
        layers: 3x3 convolutions after the strided one, per stage.
        strides: stride of each stage's first convolution (relative to the previous stage).
        neck_channels: channels each stage is mapped to before concatenation.
        out_stride: stride of the neck output relative to the pillar grid (every stage is
            resampled to it).
        lag_scale: factor on the points' time lag (s) in the decorated point features. Every
            preset uses 10 (tenths of a second): in seconds (0 .. 0.1 for 3 sweeps) the lag is
            ~1/200 of the coordinates' scale, the first linear layer all but ignored it, and the
            velocity head had no motion cue on unseen frames (held-out mAVE 2.0 m/s, predicted
            speeds ~0). The default 1.0 is what checkpoints saved before the field read back as.
        time_bin_edges_s: time lags (s) that split the points into separate pseudo-images,
            concatenated along the channels: a point of lag ``t`` goes to bin
            ``#{edges <= t}``. With ``(0.025,)`` the keyframe's points and the earlier sweeps'
            points are pillarised apart, so a moving object shows as two occupancy patterns offset
            along its velocity, which the first 3x3 convolutions see directly (the temporal
            channel stacking of Fast-and-Furious-style detectors). In one pseudo-image the max-pool
            mixes all sweeps of a pillar and the velocity head did not learn (2026-12-17, held-out
            car velocity error 4.7 m/s, predicted speeds ~0); with the bins, over 3 or 10 sweeps,
            the ``tiny`` schedule's head did not learn it either (docs/detectors.md, measured on
            val 2026-12-18). ``()``: one pseudo-image, what checkpoints saved before the field
            read back as.
    """

    pillar_channels: int = 32
    channels: tuple[int, ...] = (64, 128, 128)
    layers: tuple[int, ...] = (1, 2, 2)
    strides: tuple[int, ...] = (2, 2, 2)
    neck_channels: int = 32
    out_stride: int = 2
    lag_scale: float = 1.0
    time_bin_edges_s: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        edges = self.time_bin_edges_s
        if any(not (0 < e < float("inf")) for e in edges) or list(edges) != sorted(set(edges)):
            raise ValueError(
                f"backbone.time_bin_edges_s must be increasing positive lags in seconds, got {list(edges)}"
            )

    @property
    def out_channels(self) -> int:
        return self.neck_channels * len(self.channels)


def conv_bn_relu(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False),
        SyncBatchNorm2d(c_out, eps=1e-3, momentum=0.01),
        nn.ReLU(inplace=True),
    )


class PillarEncoder(nn.Module):
    """Points -> (B, C x T, ny, nx) pseudo-image: a linear layer + BN + ReLU per decorated point,
    max-pooled into its pillar (PointPillars' PFN with one layer), one C-channel image per time
    bin (``BackboneConfig.time_bin_edges_s``; T = 1 without edges), bin-major along the channels.
    """

    def __init__(
        self, grid: PillarGrid, channels: int, lag_scale: float = 1.0, time_bin_edges_s: tuple[float, ...] = ()
    ):
        super().__init__()
        self.grid = grid
        self.channels = channels
        self.lag_scale = lag_scale
        self.time_bin_edges_s = tuple(time_bin_edges_s)
        self.time_bins = len(self.time_bin_edges_s) + 1
        self.linear = nn.Linear(POINT_FEATURES, channels, bias=False)
        self.norm = SyncBatchNorm1d(channels, eps=1e-3, momentum=0.01)

    @property
    def out_channels(self) -> int:
        return self.channels * self.time_bins

    def forward(self, points: torch.Tensor, batch_index: torch.Tensor, batch_size: int) -> torch.Tensor:
        bins = self.time_bins
        if bins > 1:
            # Each (sample, time bin) is pillarised as a sample of its own: per-bin counts, means
            # and max-pools come from the same scatter, with no second code path.
            edges = torch.tensor(self.time_bin_edges_s, dtype=points.dtype, device=points.device)
            time_bin = torch.bucketize(points[:, 4].contiguous(), edges, right=True)
            batch_index = batch_index * bins + time_bin
        p = pillarise(points, batch_index, batch_size * bins, self.grid)
        feats = torch.relu(self.norm(self.linear(pillar_point_features(p, self.lag_scale))))
        nx, ny = self.grid.size_xy
        bev = torch.zeros(batch_size * bins * nx * ny, self.channels, dtype=feats.dtype, device=feats.device)
        # ReLU outputs are >= 0, so max-pooling onto zeros leaves empty pillars at 0.
        bev = bev.scatter_reduce_(0, p.cell[:, None].expand(-1, self.channels), feats, "amax", include_self=True)
        # contiguous(): with one bin the reshape is a channels-last *view*, and the convolutions
        # pick their kernels (and so their float summation order) by memory format; that view
        # changed every training's bits from step 1 (CenterPoint tiny, seed 0: step-1 loss
        # 21.69566 vs 21.69557 before time bins), though "no edges" is meant to be the old encoder.
        return (
            bev.view(batch_size, bins, ny, nx, self.channels)
            .permute(0, 1, 4, 2, 3)
            .reshape(batch_size, bins * self.channels, ny, nx)
            .contiguous()
        )


class SecondFPN(nn.Module):
    """SECOND backbone (strided stages of 3x3 convs) and a neck that resamples every stage to
    ``out_stride`` and concatenates them (SECOND-FPN).
    """

    def __init__(self, c_in: int, cfg: BackboneConfig):
        super().__init__()
        self.stages = nn.ModuleList()
        self.necks = nn.ModuleList()
        stride = 1
        for c_out, n_layers, s in zip(cfg.channels, cfg.layers, cfg.strides):
            blocks = [conv_bn_relu(c_in, c_out, s)] + [conv_bn_relu(c_out, c_out) for _ in range(n_layers)]
            self.stages.append(nn.Sequential(*blocks))
            stride *= s
            c_in = c_out
            if stride >= cfg.out_stride:
                k = stride // cfg.out_stride
                up = (
                    nn.ConvTranspose2d(c_out, cfg.neck_channels, k, k, bias=False)
                    if k > 1
                    else nn.Conv2d(c_out, cfg.neck_channels, 1, bias=False)
                )
            else:
                k = cfg.out_stride // stride
                up = nn.Conv2d(c_out, cfg.neck_channels, k, k, bias=False)
            self.necks.append(
                nn.Sequential(up, SyncBatchNorm2d(cfg.neck_channels, eps=1e-3, momentum=0.01), nn.ReLU(inplace=True))
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = []
        for stage, neck in zip(self.stages, self.necks):
            x = stage(x)
            outs.append(neck(x))
        return torch.cat(outs, dim=1)


class BEVEncoder(nn.Module):
    """Pillar encoder + SECOND-FPN: points -> (B, out_channels, ny / out_stride, nx / out_stride)."""

    def __init__(self, grid: PillarGrid, cfg: BackboneConfig):
        super().__init__()
        self.pillars = PillarEncoder(grid, cfg.pillar_channels, cfg.lag_scale, cfg.time_bin_edges_s)
        self.backbone = SecondFPN(self.pillars.out_channels, cfg)

    def forward(self, points: torch.Tensor, batch_index: torch.Tensor, batch_size: int) -> torch.Tensor:
        result: torch.Tensor = self.backbone(self.pillars(points, batch_index, batch_size))
        return result

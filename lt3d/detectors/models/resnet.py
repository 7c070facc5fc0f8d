"""A ResNet-style image backbone and an FPN neck, written in torch (no torchvision).

``ResNet`` returns the feature maps of its last stages (C3, C4, C5 at strides 8, 16, 32 with the
default four stages after a stride-4 stem); ``FPN`` turns them into same-width P3, P4, P5 (and
extra stride-2 levels when asked). Inputs of any size work: each stage rounds up, and the
top-down path resamples to the lateral's size.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from lt3d.detectors.models.norm import SyncBatchNorm2d

# ImageNet statistics (RGB, 0-255): a common normalisation, kept in the model with its weights.
PIXEL_MEAN = (123.675, 116.28, 103.53)
PIXEL_STD = (58.395, 57.12, 57.375)


@dataclass(frozen=True)
class ResNetConfig:
    """Backbone sizes.

    Attributes:
        stem_channels: channels of the stride-4 stem (two stride-2 3x3 convs).
        channels: output channels of each stage (strides 4, 8, 16, 32 for four stages).
        blocks: basic residual blocks per stage.
        fpn_channels: width of every FPN level.
        out_stages: how many of the last stages feed the FPN.
        extra_levels: stride-2 levels added on top of the last FPN level (P6, ...).
    """

    stem_channels: int = 16
    channels: tuple[int, ...] = (24, 48, 96, 144)
    blocks: tuple[int, ...] = (1, 1, 1, 1)
    fpn_channels: int = 64
    out_stages: int = 3
    extra_levels: int = 0

    @property
    def strides(self) -> tuple[int, ...]:
        first = 4 * 2 ** (len(self.channels) - self.out_stages)
        return tuple(first * 2**i for i in range(self.out_stages + self.extra_levels))


def conv_bn_relu(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), SyncBatchNorm2d(cout), nn.ReLU(inplace=True))


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual connection (a 1x1 projection when the shape changes)."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = SyncBatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = SyncBatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), SyncBatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)), inplace=True)
        out = self.bn2(self.conv2(out))
        return F.relu(out + (x if self.down is None else self.down(x)), inplace=True)


class ResNet(nn.Module):
    """(B,3,H,W) uint8 RGB -> the last ``out_stages`` stage outputs, finest first."""

    mean: torch.Tensor  # buffers, as mypy is to see them
    std: torch.Tensor

    def __init__(self, cfg: ResNetConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("mean", torch.tensor(PIXEL_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(PIXEL_STD).view(1, 3, 1, 1), persistent=False)
        self.stem = nn.Sequential(
            conv_bn_relu(3, cfg.stem_channels, 2), conv_bn_relu(cfg.stem_channels, cfg.stem_channels, 2)
        )
        stages, cin = [], cfg.stem_channels
        for i, (cout, n) in enumerate(zip(cfg.channels, cfg.blocks)):
            layers = [BasicBlock(cin, cout, 1 if i == 0 else 2)] + [BasicBlock(cout, cout, 1) for _ in range(n - 1)]
            stages.append(nn.Sequential(*layers))
            cin = cout
        self.stages = nn.ModuleList(stages)

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem((images.float() - self.mean) / self.std)
        outs = []
        for stage in self.stages:
            x = stage(x)
            outs.append(x)
        return outs[-self.cfg.out_stages :]


class FPN(nn.Module):
    """Lateral 1x1 + top-down nearest upsampling + 3x3 smoothing; extra levels by stride-2 convs."""

    def __init__(self, in_channels: tuple[int, ...], channels: int, extra_levels: int = 0):
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in in_channels)
        self.smooth = nn.ModuleList(nn.Conv2d(channels, channels, 3, padding=1) for _ in in_channels)
        self.extra = nn.ModuleList(nn.Conv2d(channels, channels, 3, 2, 1) for _ in range(extra_levels))

    def forward(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        lat = [conv(f) for conv, f in zip(self.lateral, feats)]
        for i in range(len(lat) - 2, -1, -1):
            lat[i] = lat[i] + F.interpolate(lat[i + 1], size=lat[i].shape[-2:], mode="nearest")
        outs = [conv(x) for conv, x in zip(self.smooth, lat)]
        for conv in self.extra:
            outs.append(conv(F.relu(outs[-1])))
        return outs


class ImageEncoder(nn.Module):
    """ResNet + FPN: images -> FPN levels at ``cfg.strides``."""

    def __init__(self, cfg: ResNetConfig):
        super().__init__()
        self.backbone = ResNet(cfg)
        self.fpn = FPN(tuple(cfg.channels[-cfg.out_stages :]), cfg.fpn_channels, cfg.extra_levels)
        self.strides = cfg.strides

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        result: list[torch.Tensor] = self.fpn(self.backbone(images))
        return result


def level_locations(size_hw: tuple[int, int], stride: int, device: torch.device | str | None = None) -> torch.Tensor:
    """(H*W, 2) image coordinates (x, y, pixels) of a level's cell centres, row-major."""
    h, w = size_hw
    ys, xs = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
    return torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=1).float() * stride + stride / 2

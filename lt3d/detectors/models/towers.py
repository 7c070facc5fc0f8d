"""Convolution towers shared by the camera heads (FCOS3D's classification and regression
branches, CenterNet2-lite's first stage): 3x3 conv + GroupNorm(8) + ReLU, repeated.
"""

from __future__ import annotations

from torch import nn


def conv_tower(channels: int, convs: int) -> nn.Sequential:
    """``convs`` blocks of 3x3 conv (``channels`` -> ``channels``), GroupNorm with 8 groups, ReLU;
    shape-preserving on (B, channels, H, W).
    """
    layers: list[nn.Module] = []
    for _ in range(convs):
        layers += [nn.Conv2d(channels, channels, 3, padding=1), nn.GroupNorm(8, channels), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)

"""Initialising a head layer's bias: a class prior (``-log((1 - p) / p)`` for probability p) or 0."""

from __future__ import annotations

import torch
from torch import nn


def init_bias(layer: nn.Module, value: float) -> None:
    """Set ``layer``'s bias to ``value``; a layer without one is a programming error."""
    bias = getattr(layer, "bias", None)
    if not isinstance(bias, torch.Tensor):
        raise TypeError(f"{type(layer).__name__} has no bias to initialise")
    nn.init.constant_(bias, value)

"""Batch normalisation that synchronises its batch statistics across DDP ranks, on CPU too.

``torch.nn.SyncBatchNorm`` refuses CPU tensors, so DDP training with gloo on CPU would normalise
each rank's half-batch on its own and give gradients that differ from one process on the union
batch. This module all-reduces the per-channel sums (differentiably, with
``torch.distributed.nn.functional.all_reduce``) so that a DDP step equals the single-process
step; outside distributed training it is exactly ``nn.BatchNorm2d``.

The all-reduce is a small autograd function of ours (sum forward, sum of the gradients backward),
since ``torch.distributed.nn.functional.all_reduce``, which does the same, is deprecated.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.distributed as dist
from torch import nn


def _distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


class _AllReduceSum(torch.autograd.Function):
    """y = sum over ranks of x; dL/dx = sum over ranks of dL/dy (every rank's loss uses y)."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        y = x.clone()
        dist.all_reduce(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:  # noqa: D102
        g = grad.clone()
        dist.all_reduce(g)
        return g


def _global_stats(
    norm: nn.modules.batchnorm._BatchNorm, sums: torch.Tensor, squares: torch.Tensor, count: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """All-reduce per-channel sums, squares and the element count; update the running stats as
    batch norm does (unbiased variance); return the batch mean and biased variance.
    """
    # torch types Function.apply as untyped; it returns forward's tensor.
    stats: torch.Tensor = _AllReduceSum.apply(torch.cat([sums, squares, sums.new_tensor([count])]))  # type: ignore[no-untyped-call]
    c = len(sums)
    n = stats[-1]
    mean = stats[:c] / n
    var = stats[c : 2 * c] / n - mean * mean
    running_mean, running_var, tracked, m = norm.running_mean, norm.running_var, norm.num_batches_tracked, norm.momentum
    if running_mean is None or running_var is None or tracked is None or m is None:
        raise ValueError("the global batch statistics need a norm that tracks running stats with a momentum")
    with torch.no_grad():
        tracked += 1
        running_mean.mul_(1 - m).add_(m * mean.detach())
        running_var.mul_(1 - m).add_(m * var.detach() * n / (n - 1))
    return mean, var


class SyncBatchNorm2d(nn.BatchNorm2d):
    """``nn.BatchNorm2d`` whose training-mode statistics are taken over all DDP ranks."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and _distributed()):
            return super().forward(x)
        mean, var = _global_stats(self, x.sum(dim=(0, 2, 3)), (x * x).sum(dim=(0, 2, 3)), x.numel() / x.shape[1])
        x_hat = (x - mean[None, :, None, None]) / torch.sqrt(var[None, :, None, None] + self.eps)
        return x_hat * self.weight[None, :, None, None] + self.bias[None, :, None, None]


class SyncBatchNorm1d(nn.BatchNorm1d):
    """``nn.BatchNorm1d`` over (N, C) rows, statistics over all DDP ranks in training."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and _distributed()):
            return super().forward(x)
        mean, var = _global_stats(self, x.sum(dim=0), (x * x).sum(dim=0), float(x.shape[0]))
        return (x - mean) / torch.sqrt(var + self.eps) * self.weight + self.bias

"""Scale-out on ``torchrun``: process-group set-up, shards, and cross-rank reductions.

``torchrun --nproc_per_node N -m lt3d train ...`` sets ``WORLD_SIZE``/``RANK``/``LOCAL_RANK``;
we initialise gloo on CPU and nccl on CUDA. Outside torchrun everything degrades to one process.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def setup(device: str) -> Dist:
    """Join the torchrun process group when launched by torchrun, else a single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device.startswith("cuda"):
        torch.cuda.set_device(local)
    return Dist(dist.get_rank(), dist.get_world_size(), local)


def count_mean(ctx: Dist):
    """A function mapping a local count tensor to its mean over ranks (identity in one process).

    Losses divide their sums by this, so with DDP's gradient averaging the step equals one
    process on the union batch: mean_r(sum_r / mean(n)) = sum(sum_r) / sum(n).
    """
    if not ctx.enabled:
        return lambda t: t

    def reduce(t: torch.Tensor) -> torch.Tensor:
        t = t.detach().clone()
        dist.all_reduce(t)
        return t / ctx.world_size

    return reduce


def all_true(ctx: Dist, flag: bool) -> bool:
    """True on every rank iff ``flag`` is true on every rank."""
    if not ctx.enabled:
        return flag
    t = torch.tensor([1.0 if flag else 0.0])
    dist.all_reduce(t, op=dist.ReduceOp.MIN)
    return bool(t.item() > 0)


def barrier(ctx: Dist) -> None:
    if ctx.enabled:
        dist.barrier()


def gather_objects(ctx: Dist, obj):
    """Rank 0 gets the list of every rank's object (in rank order); other ranks get None."""
    if not ctx.enabled:
        return [obj]
    out = [None] * ctx.world_size if ctx.is_main else None
    dist.gather_object(obj, out, dst=0)
    return out


def shutdown(ctx: Dist) -> None:
    if ctx.enabled and dist.is_initialized():
        dist.destroy_process_group()

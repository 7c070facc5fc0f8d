"""Scale-out on ``torchrun``: process-group set-up, shards, and cross-rank reductions.

``torchrun --nproc_per_node N -m lt3d train ...`` sets ``WORLD_SIZE``/``RANK``/``LOCAL_RANK``;
we initialise gloo on CPU and nccl on CUDA. Outside torchrun everything degrades to one process.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import TypeVar

import torch
import torch.distributed as dist

from lt3d.detectors.contract import Dist

T = TypeVar("T")


def setup(device: str) -> Dist:
    """Join the torchrun process group when launched by torchrun, else a single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    if not dist.is_initialized():
        backend = "nccl" if device.startswith("cuda") else "gloo"
        store = attempt_store(world)
        if store is None:
            dist.init_process_group(backend)
        else:
            dist.init_process_group(backend, store=store, rank=int(os.environ["RANK"]), world_size=world)
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device.startswith("cuda"):
        torch.cuda.set_device(local)
    return Dist(dist.get_rank(), dist.get_world_size(), local)


def attempt_store(world_size: int) -> dist.Store | None:
    """The store this attempt of a torchrun group meets in; None for torch's own ``env://``.

    torchrun's c10d rendezvous lends its agent's TCPStore to the workers and keeps it over
    restarts, so without a prefix a restarted group can read the addresses its previous attempt
    published and hang or fail to connect (gloo: "Connection refused"; nccl: a wrong port), as in
    pytorch/pytorch#135712. On one node every worker of an attempt has the same
    ``TORCHELASTIC_RESTART_COUNT``, which names the attempt's keys. Over several nodes the
    agents count restarts apart, so that count cannot name them: rank 0 says to launch with
    ``TORCH_DISABLE_SHARE_RDZV_TCP_STORE=1`` (each attempt then gets a store of its own).
    """
    if os.environ.get("TORCHELASTIC_USE_AGENT_STORE") != "True":
        return None
    if int(os.environ.get("TORCHELASTIC_MAX_RESTARTS", "0") or 0) == 0:
        return None
    if int(os.environ.get("GROUP_WORLD_SIZE", "1") or 1) > 1:
        if os.environ.get("RANK") == "0" and os.environ.get("TORCHELASTIC_RESTART_COUNT", "0") == "0":
            print(
                "lt3d: torchrun --max-restarts over several nodes: launch with TORCH_DISABLE_SHARE_RDZV_TCP_STORE=1 "
                "so that a restarted group cannot meet in its previous attempt's keys (pytorch/pytorch#135712)",
                file=sys.stderr,
            )
        return None
    from torch.distributed.constants import default_pg_timeout

    agent = dist.TCPStore(
        os.environ["MASTER_ADDR"],
        int(os.environ["MASTER_PORT"]),
        world_size,
        is_master=False,
        timeout=default_pg_timeout,
    )
    return dist.PrefixStore(f"lt3d/attempt_{os.environ.get('TORCHELASTIC_RESTART_COUNT', '0')}", agent)


def count_mean(ctx: Dist) -> Callable[[torch.Tensor], torch.Tensor]:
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


def gather_objects(ctx: Dist, obj: T) -> list[T] | None:
    """Rank 0 gets the list of every rank's object (in rank order); other ranks get None."""
    if not ctx.enabled:
        return [obj]
    out: list[T] | None = [obj] * ctx.world_size if ctx.is_main else None  # placeholders, overwritten
    dist.gather_object(obj, out, dst=0)
    return out


def shutdown(ctx: Dist) -> None:
    if ctx.enabled and dist.is_initialized():
        dist.destroy_process_group()

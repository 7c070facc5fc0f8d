"""Which device a command runs on, and the mixed-precision dtype it uses there."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from lt3d.errors import LT3DError


def amp_dtype_for(device: torch.device) -> torch.dtype:
    """The autocast dtype of ``--amp``: float16 on CUDA (with a GradScaler), bfloat16 on CPU."""
    return torch.float16 if device.type == "cuda" else torch.bfloat16


def resolve_device(device: str) -> torch.device:
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise LT3DError(f"`device='{device}'`: CUDA is not available on this machine (use `device='cpu'`)")
    if not (device == "cpu" or device.startswith("cuda")):
        raise LT3DError(f"`device` must be cpu or cuda[:N], got '{device}'")
    return torch.device(device)


@contextlib.contextmanager
def intra_op_threads(threads: int | None) -> Iterator[None]:
    """Torch's intra-op thread count set to ``threads`` inside the block (None: unchanged)."""
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)

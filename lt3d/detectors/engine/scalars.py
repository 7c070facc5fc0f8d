"""A run's scalar logs: ``metrics.csv`` always (the engine writes it), and with ``--log
tensorboard`` the same losses, learning rate, throughput and validation metrics as TensorBoard
event files under ``RUN/tensorboard`` (``tensorboard --logdir RUN``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError

LOG_KINDS = ("csv", "tensorboard")


def check_log_kind(kind: str) -> None:
    """``log`` must be a known kind, and TensorBoard importable when asked for (one line)."""
    if kind not in LOG_KINDS:
        raise LT3DError(f"`log` must be one of {', '.join(LOG_KINDS)}, got '{kind}'")
    if kind == "tensorboard":
        try:
            from torch.utils.tensorboard import SummaryWriter  # noqa: F401
        except ImportError:
            raise LT3DError(
                "`log='tensorboard'` needs the tensorboard package "
                "(pip install 'lt3d-fuse[tensorboard]'); `log='csv'` needs nothing"
            ) from None


class ScalarLog:
    """Writes the engine's per-step rows (``metrics.csv``'s fields) and validation metrics to
    TensorBoard when ``kind`` is ``tensorboard``; does nothing for ``csv`` (or off rank 0).
    """

    def __init__(self, run_dir: Path | None, kind: str = "csv"):
        self.writer = None
        if run_dir is not None and kind == "tensorboard":
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(Path(run_dir) / "tensorboard"))

    def steps(self, rows: list[dict[str, Any]]) -> None:
        if self.writer is None:
            return
        for row in rows:
            step = int(row["step"])
            self.writer.add_scalar("train/loss", float(row["loss"]), step)
            for name, value in json.loads(row["parts"]).items():
                self.writer.add_scalar(f"train/{name}", float(value), step)
            self.writer.add_scalar("train/lr", float(row["lr"]), step)
            self.writer.add_scalar("train/samples_per_s", float(row["samples_per_s"]), step)
        self.writer.flush()

    def validation(self, split: str, metrics: dict[str, float], step: int) -> None:
        if self.writer is None:
            return
        for group, value in metrics.items():
            self.writer.add_scalar(f"{split}/{group}", float(value), step)
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()

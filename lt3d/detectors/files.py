"""A trained detector from a checkpoint to a detection table on disk: what ``lt3d-fuse detect``
does after its checks and settings, and what the study does for each of its tables.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from lt3d.data.datasets import DatasetSplit
    from lt3d.detectors.contract import DetectorPlugin, LoadedCheckpoint
    from lt3d.tables.table import Table

# Opens the display of a count of ``total`` units (samples or images); yields ``update(done)``.
CountDisplay = Callable[[int], AbstractContextManager[Callable[[int], None]]]


def _no_count(total: int) -> AbstractContextManager[Callable[[int], None]]:
    return nullcontext(lambda _done: None)


def check_detect_output(plugin: type[DetectorPlugin], output: str | Path, overwrite: bool = False) -> None:
    """Before any work: ``output`` must not exist (unless ``overwrite``) and must have a suffix
    for the plug-in's table kind (a Boxes2D detector's tables are Parquet or CSV, ...).
    """
    from lt3d.convert.formats import check_detections_output
    from lt3d.files import check_file_output

    check_file_output(output, [], overwrite)
    check_detections_output(output, plugin.output_kind)


@dataclass(frozen=True)
class Detected:
    """What ``detect_to_file`` made: the table as written (None on the ranks other than 0 under
    torchrun, which write nothing), how many units (samples or images) the split has and how many
    samples.
    """

    table: Table | None
    units: int
    samples: int


def detect_to_file(
    plugin: type[DetectorPlugin],
    ck: LoadedCheckpoint,
    output: str | Path,
    dataset: DatasetSplit,
    *,
    device: str = "cpu",
    batch_size: int = 4,
    workers: int = 0,
    counting: CountDisplay = _no_count,
) -> Detected:
    """Run the checkpoint ``ck`` of ``plugin`` over one split of a dataset (``open_source`` in
    the checkpoint's taxonomy, no GT read) and write its table to ``output``
    (``write_detections``: every sample declared). ``counting`` opens the display of the units
    detected. ``check_detect_output`` is the check to make before loading the checkpoint.
    """
    from lt3d.convert.formats import write_detections

    source = plugin.open_source(ck.config, dataset, taxonomy=ck.taxonomy, with_gt=False)
    with counting(len(source)) as update:
        table = plugin.detect(
            ck,
            source,
            device=device,
            batch_size=batch_size,
            workers=workers,
            progress=lambda done, total: update(done),
        )
    if table is not None:
        write_detections(table, output)
    return Detected(table, len(source), len(source.sample_tokens))

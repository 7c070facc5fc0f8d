"""Which dataset a command reads, and its ground truth in one shape.

Every command that reads a dataset takes exactly one of ``--dataroot`` (nuScenes format: real
nuScenes or the synthetic world), ``--infos`` (an mmdet3d infos file) or ``--av2-root`` (an AV2
sensor-dataset root). ``dataset_kind`` is that rule, written once; a ``DatasetSplit`` is one split
of such a dataset, the value the readers, the detectors' sources and the study pass around;
``read_dataset_gt`` returns each reader's tables as the one ``GTDir`` shape (GT, frames, cameras,
bike racks).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from lt3d.errors import LT3DError
from lt3d.tables.gt_dir import GTDir
from lt3d.taxonomy import Taxonomy

DatasetKind = Literal["nuscenes", "infos", "av2"]


def dataset_kind(dataroot: Path | None = None, infos: Path | None = None, av2_root: Path | None = None) -> DatasetKind:
    """The kind of the one dataset given; none or several is one line naming the three options."""
    options: tuple[tuple[DatasetKind, Path | None], ...] = (("nuscenes", dataroot), ("infos", infos), ("av2", av2_root))
    given = [kind for kind, path in options if path is not None]
    if len(given) != 1:
        raise LT3DError("give exactly one of `dataroot` (nuScenes format), `infos` or `av2_root`")
    return given[0]


@dataclass(frozen=True)
class DatasetSplit:
    """One split of one dataset: exactly one of ``dataroot`` (a nuScenes-format root, with its
    ``version``: by default the one present), ``infos`` (an mmdet3d infos file, one split
    already: ``split`` is not read) or ``av2_root`` (an AV2 sensor-dataset root, whose folder
    ``split`` is read). Constructing one checks the one-of rule (``dataset_kind``); paths given
    as strings are kept as ``Path``.

    Example: ``DatasetSplit(dataroot=Path("world"), split="test")``.
    """

    dataroot: Path | None = None
    version: str | None = None
    split: str = "val"
    infos: Path | None = None
    av2_root: Path | None = None

    def __post_init__(self) -> None:
        for name in ("dataroot", "infos", "av2_root"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, Path):
                object.__setattr__(self, name, Path(value))
        dataset_kind(self.dataroot, self.infos, self.av2_root)

    @property
    def kind(self) -> DatasetKind:
        """``"nuscenes"``, ``"infos"`` or ``"av2"``: which of the three roots is given."""
        return dataset_kind(self.dataroot, self.infos, self.av2_root)

    @property
    def root(self) -> Path:
        """The one path given (the dataroot, the infos file or the AV2 root)."""
        root = self.dataroot or self.infos or self.av2_root
        assert root is not None  # __post_init__ checked that one is given
        return root

    @property
    def where(self) -> str:
        """The split as an error message names it: the infos file, or the root and its split."""
        return str(self.infos) if self.infos is not None else f"{self.root} (split {self.split})"


def read_dataset_gt(dataset: DatasetSplit, taxonomy: Taxonomy | str = "nuscenes-lt3d") -> GTDir:
    """The GT_DIR tables of one split of a dataset.

    nuScenes format: the split's samples in ``taxonomy`` (global frame, with bike racks); infos:
    the file's samples and its 10 classes (an ``InfosTables``, which also counts the boxes it
    dropped); AV2: the split's logs in the AV2 taxonomy (ego frame). No 2D GT (``gt2d``).
    """
    if dataset.infos is not None:
        from lt3d.data.mmdet3d_infos import read_infos

        return read_infos(dataset.infos)
    if dataset.av2_root is not None:
        from lt3d.data.av2 import AV2Dataset

        return AV2Dataset(dataset.av2_root, dataset.split).gt_tables()
    from lt3d.data.nuscenes import NuScenesDataset
    from lt3d.data.nuscenes_version import resolve_version

    root = dataset.root
    return NuScenesDataset(root, resolve_version(root, dataset.version)).split_gt(dataset.split, taxonomy)


def export_gt(
    output: str | Path,
    dataset: DatasetSplit,
    *,
    taxonomy: Taxonomy | str = "nuscenes-lt3d",
    progress: Callable[[str], None] | None = None,
) -> tuple[GTDir, list[Path]]:
    """One split's GT_DIR written to ``output`` (atomically: the folder appears whole or not at
    all): ``read_dataset_gt``'s tables and, where the dataset has cameras, the GT projected into
    them (``gt2d``). ``progress`` is told as each of the three stages starts.

    Returns:
        The GT_DIR as written and the files written.
    """
    from dataclasses import replace

    from lt3d.files import atomic_output_dir, final_paths
    from lt3d.tables.gt_dir import write_gt_dir

    say = progress or (lambda _message: None)
    say("reading the annotations")
    gt_dir = read_dataset_gt(dataset, taxonomy)
    if gt_dir.cameras is not None and len(gt_dir.cameras):
        from lt3d.data.gt2d import project_gt_2d

        say("projecting the GT into the cameras (2D GT)")
        gt_dir = replace(gt_dir, gt2d=project_gt_2d(gt_dir.table("gt"), gt_dir.cameras))
    say(f"writing {output}")
    with atomic_output_dir(output) as tmp:
        written = final_paths(write_gt_dir(tmp, gt_dir), tmp, output)
    return gt_dir, written

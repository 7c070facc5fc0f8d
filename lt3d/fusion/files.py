"""A fusion stage from files to a file: read the LiDAR table and the evidence, run the stage, write
its table with a provenance entry that names each input file with its SHA-256.

What ``lt3d-fuse filter``, ``rescore``, ``latefuse`` and ``run`` do, and what the study does for
its fused rows: the output rules are checked before any file is read (never over an input, an
existing output only with ``overwrite``, a table suffix; the evidence the stage needs is there).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError
from lt3d.tables.table import Table

EVIDENCE_ROLES = ("rgb", "boxes2d", "cameras")


def load_evidence(
    rgb: str | Path | None = None,
    boxes2d: str | Path | None = None,
    cameras: str | Path | None = None,
    taxonomy: str | None = None,
    image_map: str | Path | None = None,
) -> Any:
    """The ``Evidence`` read from its files: RGB 3D detections, 2D detections (Parquet, CSV, a
    folder of txt files or COCO results, which resolve their images through ``image_map`` and the
    cameras) and the cameras table (or a GT_DIR holding ``cameras.parquet``). String columns stay
    dictionary codes: the stages only compare, group and copy them.
    """
    from lt3d.convert.formats import read_rgb_boxes3d, read_table
    from lt3d.fusion.stage import Evidence
    from lt3d.tables import TableKind, read_parquet
    from lt3d.tables.gt_dir import CAMERAS_FILE

    if cameras is not None and Path(cameras).is_dir():
        # a GT_DIR: its cameras.parquet (what `lt3d-fuse gt` writes next to gt.parquet)
        if not (Path(cameras) / CAMERAS_FILE).is_file():
            raise LT3DError(f"`cameras` {cameras}: a folder without {CAMERAS_FILE}; give the cameras table")
        cameras = Path(cameras) / CAMERAS_FILE
    cams = read_parquet(cameras, TableKind.CAMERAS) if cameras else None
    rgb_table = read_rgb_boxes3d(rgb, taxonomy=taxonomy, dictionary_strings=True) if rgb else None
    b2d = (
        read_table(
            boxes2d,
            taxonomy=taxonomy,
            dictionary_strings=True,
            image_map=Path(image_map) if image_map is not None else None,
            cameras=cams,
        )
        if boxes2d
        else None
    )
    if b2d is not None and b2d.kind is not TableKind.BOXES2D:
        raise LT3DError(f"{boxes2d}: is a {b2d.kind.value} table, expected boxes2d")
    if image_map is not None and boxes2d is None:
        raise LT3DError("`image_map` maps the images of COCO `boxes2d`, which were not given")
    return Evidence(rgb=rgb_table, boxes2d=b2d, cameras=cams)


def fuse_files(
    stage: Any,
    lidar: str | Path,
    output: str | Path,
    *,
    rgb: str | Path | None = None,
    boxes2d: str | Path | None = None,
    cameras: str | Path | None = None,
    taxonomy: str | None = None,
    image_map: str | Path | None = None,
    overwrite: bool = False,
    tool: str = "lt3d.fusion.files",
    before: Callable[[Table], None] | None = None,
) -> tuple[Any, Table]:
    """Run ``stage`` (a stage or a ``Pipeline``) on the LiDAR table in ``lidar`` with the evidence
    files given, and write its table to ``output`` (Parquet or nuScenes JSON, by suffix).

    Refused before any file is read: ``output`` is an input, exists (unless ``overwrite``) or has
    no table suffix, or the stage lacks evidence it needs. ``before(lidar_table)`` is called once
    the LiDAR table is read, before the stage runs. The output's provenance gets
    ``{"tool": tool, "inputs": {role: {path, sha256}}}``; the inputs are hashed in a thread while
    they are read and fused (hashlib and pyarrow release the GIL).

    Returns:
        The stage's ``StageResult`` (its table as written) and the LiDAR table it read.
    """
    from lt3d.convert.formats import check_boxes3d_output, read_boxes3d, write_boxes3d
    from lt3d.files import check_file_output, input_records
    from lt3d.fusion.stage import check_needs

    evidence_paths = {"rgb": rgb, "boxes2d": boxes2d, "cameras": cameras}
    check_file_output(output, [lidar, image_map, *[p for p in evidence_paths.values() if p is not None]], overwrite)
    check_boxes3d_output(output)
    check_needs(stage, {role for role, path in evidence_paths.items() if path is not None})
    with ThreadPoolExecutor(1) as pool:
        records = pool.submit(input_records, {"lidar": lidar, **evidence_paths})
        lidar_table = read_boxes3d(lidar, taxonomy=taxonomy, dictionary_strings=True)
        evidence = load_evidence(rgb, boxes2d, cameras, lidar_table.taxonomy, image_map)
        if before is not None:
            before(lidar_table)
        result = stage(lidar_table, evidence)
        table = result.table.with_provenance({"tool": tool, "inputs": records.result()})
    write_boxes3d(table, output)
    return result, lidar_table


@dataclass(frozen=True)
class Calibrated:
    """What ``calibrate_files`` fitted: the calibration (as written), what was fitted ("c fitted and
    LiDAR thresholds") and a line per class that something was fitted for.
    """

    calibration: Any
    what: str
    notes: tuple[str, ...]

    @property
    def classes(self) -> int:
        return len({line.split()[0] for line in self.notes})


def calibrate_files(
    lidar: str | Path,
    boxes2d: str | Path,
    cameras: str | Path,
    gt: str | Path,
    output: str | Path,
    *,
    preset: str = "lt3d-lf",
    method: str = "coordinate",
    start: str | Path | None = None,
    step: float = 0.1,
    threshold_step: float = 0.01,
    relabel: str | None = None,
    iou: float | None = None,
    taxonomy: str | None = None,
    image_map: str | Path | None = None,
    overwrite: bool = False,
) -> Calibrated:
    """Fit late fusion's calibration on a held-out split from its files and write it as JSON.

    The rule of ``preset`` (lt3d-lf or lt3d-lf-ijcv) starts from ``start`` (a preset name or a
    calib.json; default: the preset's own) and, with ``method`` "coordinate", gets its per-class
    ``c`` by the follow-up's coordinate search (``fit_coordinate``, step ``step``) or, with "platt",
    per-class Platt coefficients (``fit_platt``); a rule with per-class LiDAR thresholds
    (lt3d-lf-ijcv) gets those fitted too (``fit_thresholds``, step ``threshold_step``). ``gt`` is the
    split's GT_DIR. Refused before any work: ``output`` is an input, exists (unless ``overwrite``)
    or is not .json, or a step is not a finite number > 0.
    """
    from lt3d.convert.formats import read_boxes3d
    from lt3d.files import check_file_output, write_text
    from lt3d.fusion.calibration import Calibration
    from lt3d.fusion.calibration_fit import fit_coordinate, fit_platt, fit_thresholds
    from lt3d.fusion.latefusion import LateFusion
    from lt3d.fusion.stage import Evidence
    from lt3d.tables.gt_dir import read_gt_dir

    start = str(start or preset)
    check_file_output(
        output, [lidar, boxes2d, cameras, image_map, start if start.endswith(".json") else None], overwrite
    )
    for name, value in (("step", step), ("threshold_step", threshold_step)):
        if not 0 < value < float("inf"):
            raise LT3DError(f"`{name}` must be a finite number > 0, got {value}")
    if method not in ("coordinate", "platt"):
        raise LT3DError(f"`method` must be coordinate or platt, got '{method}'")
    if Path(output).suffix.lower() != ".json":
        raise LT3DError(f"{output}: the calibration is written as .json")
    base = Calibration.from_preset(start) if not start.endswith(".json") else Calibration.read(start)
    overrides = {k: v for k, v in (("relabel", relabel), ("iou_threshold", iou)) if v is not None}
    stage = LateFusion.from_preset(preset, calibration=replace(base, rule=preset), **overrides)
    lidar_table = read_boxes3d(lidar, taxonomy=taxonomy, dictionary_strings=True)
    evidence = load_evidence(None, boxes2d, cameras, lidar_table.taxonomy, image_map)
    gt_dir = read_gt_dir(gt)
    notes: list[str] = []

    def note(cls: str, text: str) -> None:
        notes.append(f"  {cls:22s} {text}")

    split = Evidence(boxes2d=evidence.boxes2d, cameras=evidence.cameras)
    if method == "platt":
        fitted = fit_platt(stage, lidar_table, split, gt_dir)
        for cls, cal in fitted.classes.items():
            if cal.platt_2d or cal.platt_3d:
                note(cls, f"2D {_platt_text(cal.platt_2d):>18s}  3D {_platt_text(cal.platt_3d):>18s}  p {cal.p:.3f}")
        what = "Platt coefficients fitted"
    else:
        fitted = fit_coordinate(
            stage,
            lidar_table,
            split,
            gt_dir,
            step=step,
            progress=lambda cls, c0, c1: note(cls, f"c {c0:.2f} -> {c1:.2f}"),
        )
        what = "c fitted"
    if stage.min_lidar_score_per_class:  # the rule has per-class LiDAR thresholds: fitted with c
        fitted = fit_thresholds(
            replace(stage, calibration=fitted),
            lidar_table,
            split,
            gt_dir,
            step=threshold_step,
            progress=lambda cls, t0, t1: note(cls, f"LiDAR threshold {t0:.2f} -> {t1:.2f}"),
        )
        what += " and LiDAR thresholds"
    write_text(output, json.dumps(fitted.to_json(), indent=1))
    return Calibrated(fitted, what, tuple(notes))


def _platt_text(coefficients: tuple[float, float] | None) -> str:
    return "-" if coefficients is None else f"{coefficients[0]:.2f}*logit+{coefficients[1]:.2f}"


def ensemble_files(
    stage: Any,
    tables: Sequence[str | Path],
    output: str | Path,
    *,
    taxonomy: str | None = None,
    overwrite: bool = False,
) -> tuple[Any, int]:
    """Fuse the detection tables in ``tables`` with ``stage`` (an ``Ensemble``) and write the
    fused table to ``output`` (Parquet or nuScenes JSON, by suffix); refused before any file is
    read where ``output`` is an input, exists (unless ``overwrite``) or has no table suffix.

    Returns:
        The stage's ``StageResult`` (its table as written) and how many boxes the inputs held.
    """
    from lt3d.convert.formats import check_boxes3d_output, read_boxes3d, write_boxes3d
    from lt3d.files import check_file_output

    check_file_output(output, list(tables), overwrite)
    check_boxes3d_output(output)
    read = [read_boxes3d(t, taxonomy=taxonomy, dictionary_strings=True) for t in tables]
    result = stage.ensemble(read)
    write_boxes3d(result.table, output)
    return result, sum(len(t) for t in read)


def sweep_files(
    lidar: str | Path,
    rgb: str | Path,
    gt: str | Path,
    output: str | Path,
    radii_m: Sequence[float],
    *,
    base: Any = None,
    protocol: str | None = None,
    taxonomy: str | None = None,
    workers: int | None = None,
    plot_format: str = "png",
    dpi: int = 150,
    overwrite: bool = False,
    notice: Callable[[str], None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[Any, list[Path]]:
    """The filter ``base`` (default ``Filter()``) at each radius of ``radii_m`` and unfiltered,
    each scored on the GT_DIR ``gt`` (``sweep_radii``), written to the report folder ``output``
    (sweep.json, best_radii.json and the figure as ``plot_format`` at ``dpi``).

    ``protocol`` None infers it from the LiDAR table's labels and says which and why through
    ``notice``. Refused before any file is read where the folder exists and is not empty (unless
    ``overwrite``), ``dpi`` is bad or a radius is negative or not finite.

    Returns:
        The ``SweepResult`` and the files written.
    """
    from lt3d.convert.formats import read_boxes3d, read_rgb_boxes3d
    from lt3d.eval import load_config
    from lt3d.files import atomic_output_dir, check_report_folder, final_paths
    from lt3d.fusion.filter import Filter
    from lt3d.fusion.sweep import sweep_radii
    from lt3d.plotting import PlotStyle
    from lt3d.tables.gt_dir import read_gt_dir

    PlotStyle(plot_format, dpi)  # a bad dpi is refused before the sweep runs
    check_report_folder(output, overwrite)
    radii = [float(r) for r in radii_m]
    if not radii or not all(math.isfinite(r) and r >= 0 for r in radii):
        raise LT3DError(f"`radii_m` needs one or more finite radii >= 0 m, got {radii}")
    lidar, rgb, gt = Path(lidar), Path(rgb), Path(gt)
    base = base if base is not None else Filter()
    gt_dir = read_gt_dir(gt)
    lidar_table = None
    if protocol is None:
        from lt3d.eval.protocol_choice import infer_protocol

        lidar_table = read_boxes3d(lidar, taxonomy=taxonomy)
        protocol, why = infer_protocol(gt_dir.table("gt"), lidar_table)
        if notice is not None:
            notice(f"protocol {protocol} ({why}; `protocol` chooses another)")
    cfg = load_config(protocol, taxonomy=taxonomy)
    labels = taxonomy or cfg.taxonomy.name
    if lidar_table is None or lidar_table.taxonomy != labels:  # read once where its labels are the protocol's
        lidar_table = read_boxes3d(lidar, taxonomy=labels)
    result = sweep_radii(
        lidar_table,
        read_rgb_boxes3d(rgb, taxonomy=labels),
        gt_dir,
        cfg=cfg,
        radii=radii,
        base=base,
        workers=workers,
        progress=progress,
        title=f"{lidar.stem} filtered by {rgb.stem}, {gt.name} ({cfg.name})",
    )
    with atomic_output_dir(output) as tmp:  # the folder appears whole or not at all
        written = final_paths(result.write(tmp, base, plot_format=plot_format, dpi=dpi), tmp, output)
    return result, written

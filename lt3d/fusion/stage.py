"""The stage protocol, evidence bundle, per-class summaries and pipelines.

A stage takes the LiDAR detections plus an ``Evidence`` bundle and returns a ``StageResult``: a
new table (same columns, same row order for the rows it keeps; inputs untouched) and a per-class
summary. ``a | b`` and ``Pipeline([a, b])`` compose stages; a pipeline is a stage.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Collection
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any, Protocol, runtime_checkable

import numpy as np

from lt3d.errors import LT3DError
from lt3d.tables.provenance import evidence_records
from lt3d.tables.schema import TableKind
from lt3d.tables.table import Table, column_codes, require_table, unique_strings


@dataclass(frozen=True)
class Evidence:
    """What fusion stages may use besides the LiDAR detections.

    Attributes:
        rgb: Boxes3D camera detections (same frame as the LiDAR table), with a ``camera``
            column when they are to be projected as 2D evidence.
        boxes2d: Boxes2D image detections.
        cameras: Cameras table (intrinsics and camera-to-frame poses per sample).
        others: Boxes3D tables of other detectors (or seeds, or flips) of the same samples, for
            the ensemble.
    """

    rgb: Table | None = None
    boxes2d: Table | None = None
    cameras: Table | None = None
    others: tuple[Table, ...] = ()

    def __post_init__(self) -> None:
        rgb = self.rgb
        if isinstance(rgb, Table) and rgb.kind is TableKind.BOXES2D:
            raise LT3DError(
                "Evidence: rgb holds 2D boxes; rgb is RGB 3D detections (a Boxes3D table, e.g. FCOS3D's) "
                "for the filter; 2D boxes go in boxes2d and feed Rescore or LateFusion"
            )
        for name, kind in (("rgb", TableKind.BOXES3D), ("boxes2d", TableKind.BOXES2D), ("cameras", TableKind.CAMERAS)):
            require_table(getattr(self, name), name, "Evidence", kind, optional=True)
        if not isinstance(self.others, tuple):
            object.__setattr__(self, "others", tuple(self.others))
        for i, table in enumerate(self.others):
            require_table(table, f"others[{i}]", "Evidence", TableKind.BOXES3D)

    def table(self, name: str) -> Table:
        """The evidence table ``name`` (``rgb``, ``boxes2d`` or ``cameras``), which a stage's
        ``needs()`` has made sure of; missing, it is named in one line.
        """
        table: Table | None = getattr(self, name)
        if table is None:
            raise LT3DError(f"`{name}` evidence was not given")
        return table

    def names(self) -> frozenset[str]:
        """The evidence this bundle holds, by field name (``others`` when it has any)."""
        held = {name for name in ("rgb", "boxes2d", "cameras") if getattr(self, name) is not None}
        return frozenset(held | ({"others"} if self.others else set()))


def check_needs(stage: Any, given: Collection[str]) -> None:
    """Raise before any work, and before any file is read, when a stage (each stage of a
    pipeline) lacks evidence it ``needs()``; ``given``: the names of the evidence there is.
    """
    for inner in getattr(stage, "stages", None) or (stage,):
        needs = getattr(inner, "needs", None)
        for alternatives in needs() if needs is not None else ():
            if not set(alternatives) & set(given):
                said = " or ".join(f"`{name}`" for name in alternatives)
                raise LT3DError(f"stage '{inner.name}' needs {said} evidence, which was not given")


@dataclass(frozen=True)
class StageSummary:
    """Per-class counts of what a stage did, e.g. {"kept": .., "removed": ..}."""

    stage: str
    counts: dict[str, dict[str, int]]

    def totals(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for per_class in self.counts.values():
            for key, n in per_class.items():
                out[key] = out.get(key, 0) + n
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"stage": self.stage, "counts": self.counts, "totals": self.totals()}

    def __repr__(self) -> str:
        totals = ", ".join(f"{k} {v:,}" for k, v in self.totals().items())
        return f"StageSummary({self.stage}: {totals}; {len(self.counts)} classes)"

    def table(self, to: str = "arrow") -> Any:
        """One row per class: ``class`` and one column per count (kept, removed, ...)."""
        import pyarrow as pa

        from lt3d.tables.arrow import as_frame

        keys = list(dict.fromkeys(k for per_class in self.counts.values() for k in per_class))
        cols: dict[str, list[Any]] = {"class": list(self.counts)}
        cols.update({k: [self.counts[c].get(k, 0) for c in self.counts] for k in keys})
        return as_frame(pa.table(cols), to)


@dataclass(frozen=True)
class StageResult:
    """A stage's output table and what each stage did (one summary per stage of a pipeline)."""

    table: Table
    summaries: tuple[StageSummary, ...] = field(default_factory=tuple)

    def __repr__(self) -> str:
        return f"StageResult({len(self.table):,} rows; " + "; ".join(map(repr, self.summaries)) + ")"


def class_counts(table: Table, masks: dict[str, np.ndarray]) -> dict[str, dict[str, int]]:
    """Per-class counts of several boolean masks over the rows of ``table``."""
    names = sorted(unique_strings(table, "label"))
    codes = column_codes(table, "label", names)
    out: dict[str, dict[str, int]] = {name: {} for name in names}
    for key, mask in masks.items():
        counts = np.bincount(codes[mask], minlength=len(names))
        for name, n in zip(names, counts):
            out[name][key] = int(n)
    return out


@runtime_checkable
class Stage(Protocol):
    @property
    def name(self) -> str: ...

    def __call__(self, lidar: Table, evidence: Evidence) -> StageResult: ...


class ComposableStage:
    """Mixin giving ``|`` composition, evidence checks, output names and provenance stamping to
    stage dataclasses.
    """

    name = "stage"

    def needs(self) -> tuple[tuple[str, ...], ...]:
        """The evidence the stage cannot run without: each entry names ``Evidence`` fields of which
        at least one must be given (``(("cameras",), ("boxes2d", "rgb"))``).
        """
        return ()

    def check_evidence(self, evidence: Evidence) -> None:
        """Raise before any work when evidence the stage needs is missing (``check_needs``)."""
        check_needs(self, evidence.names())

    def output_slug(self) -> str:
        """A short name for the stage and its parameters, for default output file names
        (``cp.filter-r2.parquet``): two stages with other settings never share one.
        """
        try:
            default = type(self)()
        except TypeError:  # a stage without defaults for every parameter: always the digest
            default = None
        return slug_text(self.name) + digest_unless(self, default)

    def __or__(self, other: Stage) -> Pipeline:
        left = self.stages if isinstance(self, Pipeline) else (self,)
        right = other.stages if isinstance(other, Pipeline) else (other,)
        return Pipeline((*left, *right))

    def __repr__(self) -> str:
        """The parameters that differ from the defaults, long lists cut (``parameters()`` has all)."""
        shown = []
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if (
                f.name == "name"
                or value == f.default
                or (f.default_factory is not MISSING and value == f.default_factory())
            ):
                continue
            shown.append(f"{f.name}={_short(value)}")
        return f"{type(self).__name__}({', '.join(shown)})"

    def parameters(self) -> dict[str, Any]:
        params = asdict(self)  # type: ignore[call-overload]
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items() if k != "name"}

    def stamp(self, table: Table, *evidence: Table | None, evidence_used: str | None = None) -> Table:
        """Append this stage's entry; the evidence tables' training records come along, so the
        evaluator's overlap guard also sees the detectors that shaped the scores. ``evidence_used``
        names the evidence the scores came from, where a stage chooses among what it was given.
        """
        entry: dict[str, Any] = {"stage": self.name, "parameters": self.parameters()}
        if evidence_used is not None:
            entry["evidence_used"] = evidence_used
        records = evidence_records(*evidence)
        if records:
            entry["evidence_training"] = records
        return table.with_provenance(entry)


def slug_text(value: Any) -> str:
    """``value`` for a file name: a float as ``%g``, anything else as text, runs of other
    characters than letters, digits and dots as one ``-``.
    """
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return re.sub(r"[^A-Za-z0-9.]+", "-", text).strip("-")


def digest_unless(stage: Any, default: Any) -> str:
    """``-<6 hex>`` of the stage's parameters when they differ from ``default`` beyond what its
    slug already says: two runs with other settings never share a default output name.
    """
    if stage == default:
        return ""
    text = json.dumps(stage.parameters(), sort_keys=True, default=str)
    return "-" + hashlib.sha256(text.encode()).hexdigest()[:6]


def _short(value: Any, limit: int = 4) -> str:
    if isinstance(value, ComposableStage):
        return repr(value)
    if isinstance(value, (tuple, list)):
        items = [_short(v) for v in value[:limit]]
        more = f", … +{len(value) - limit}" if len(value) > limit else ""
        return "(" + ", ".join(items) + more + ")"
    if isinstance(value, dict):
        items = [f"{k}: {_short(v)}" for k, v in list(value.items())[:limit]]
        more = f", … +{len(value) - limit}" if len(value) > limit else ""
        return "{" + ", ".join(items) + more + "}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check_same_frame(stage: str, table: Table | None, what: str, other: Table | None, other_what: str) -> None:
    """Two tables a stage combines must declare the same frame (when both declare one): an
    ego-frame table projected with global-frame poses gives silently wrong results.
    """
    if table is None or other is None or table.frame is None or other.frame is None or table.frame is other.frame:
        return
    raise LT3DError(
        f"{stage}: the {what} table is in the {table.frame.value} frame but the {other_what} table in the "
        f"{other.frame.value} frame"
    )


MIN_EVIDENCE_SHARE = 0.5


def check_evidence_covers(
    stage: str, lidar: Table, evidence: Table | None, what: str, min_share: float = MIN_EVIDENCE_SHARE
) -> None:
    """Evidence of other samples (another split's 2D boxes or cameras) would leave every box
    unmatched and exit 0: refuse when it covers fewer than ``min_share`` of the LiDAR table's
    samples. Checked where the evidence declares the samples it covers (what ``detect``, ``gt``
    and the converters write): a hand-made table without that list may rightly hold no row of a
    sample, and then nothing can be told from it.
    """
    if evidence is None or evidence.samples is None:
        return
    samples = lidar.sample_list()
    if not samples:
        return
    have = set(evidence.sample_list())
    shared = sum(token in have for token in samples)
    if shared < min_share * len(samples):
        raise LT3DError(
            f"stage '{stage}': the {what} cover {shared} of the LiDAR table's {len(samples)} samples "
            f"(evidence of other samples: another split?); give the {what} of the same samples"
        )


# Share of a camera's 2D boxes that may fall outside its image before the table is refused as
# being on another pixel scale (detectors clip to the image; a few boxes may overhang by rounding).
MAX_OUTSIDE_SHARE = 0.02
OUTSIDE_TOLERANCE_PX = 0.5


def check_boxes2d_in_images(stage: str, boxes2d: Table | None, cameras: Table | None) -> None:
    """2D boxes on another pixel scale than the cameras (a full-resolution run against a
    quarter-size cameras table) match nothing, down-weight every box and keep the ranking, so the
    AP does not move and the stage looks useless: refuse a table in which more than
    ``MAX_OUTSIDE_SHARE`` of some camera's boxes leave ``[0, width] x [0, height]``, naming the
    camera, the image size and how far the boxes reach.
    """
    if boxes2d is None or cameras is None or len(boxes2d) == 0:
        return
    from lt3d.cameras.rig import CameraRig, camera_rows

    rig = CameraRig.from_table(cameras)
    row = camera_rows(boxes2d, rig)  # each box's camera row by codes (string keys cost seconds at val scale)
    known = row >= 0
    row = row[known]
    names = sorted(set(rig.cameras))
    box_camera = np.searchsorted(names, rig.cameras)[row] if rig.cameras else row
    width, height = rig.wh[row, 0], rig.wh[row, 1]
    x1, y1, x2, y2 = (np.asarray(boxes2d.col(c), dtype=np.float64)[known] for c in ("x1", "y1", "x2", "y2"))
    tol = OUTSIDE_TOLERANCE_PX
    outside = (x1 < -tol) | (y1 < -tol) | (x2 > width + tol) | (y2 > height + tol)
    boxes = np.bincount(box_camera, minlength=len(names))
    shares = np.bincount(box_camera, weights=outside, minlength=len(names)) / np.maximum(boxes, 1)
    for code in np.flatnonzero((boxes > 0) & (shares > MAX_OUTSIDE_SHARE))[:1]:
        mine = box_camera == code
        w, h = int(width[mine].max()), int(height[mine].max())
        reach_x, reach_y = float(x2[mine].max()), float(y2[mine].max())
        raise LT3DError(
            f"stage '{stage}': {100 * shares[code]:.0f} % of camera {names[code]}'s 2D boxes fall outside its "
            f"{w}x{h} images (they reach x {reach_x:.0f}, y {reach_y:.0f}: "
            f"{max(reach_x / w, reach_y / h):.1f}x the image size); the 2D boxes and the cameras "
            "table are on different pixel scales (a full-resolution run against resized images?)"
        )


def no_camera_mask(stage: str, lidar: Table, cameras: Table | None) -> np.ndarray:
    """(N,) bool: the LiDAR boxes whose sample has no camera rows (no 2D evidence can ever apply to
    them); warned once, naming the samples (or, for AV2 tokens ``log:timestamp``, the logs).
    """
    if cameras is None or len(lidar) == 0:
        return np.zeros(len(lidar), dtype=bool)
    from lt3d.errors import summarise_items, warn

    missing = column_codes(lidar, "sample_token", unique_strings(cameras, "sample_token")) < 0
    if missing.any():
        import pyarrow as pa
        import pyarrow.compute as pc

        tokens = pc.unique(lidar.data.column("sample_token").filter(pa.array(missing))).to_pylist()
        lost = sorted(str(t) for t in tokens)
        logs = sorted({t.rsplit(":", 1)[0] for t in lost if ":" in t})
        where = (
            f"log(s) {summarise_items(logs)}"
            if logs and len(logs) < len(lost)
            else f"sample(s) {summarise_items(lost)}"
        )
        warn(
            f"{stage}: {int(missing.sum())} LiDAR box(es) in {len(lost)} sample(s) have no camera rows "
            f"({where}): left as they are and counted as no_camera, not as rescored"
        )
    return missing


def check_lidar(lidar: Table, stage: str) -> None:
    require_table(lidar, "the LiDAR input", f"stage '{stage}'")
    if lidar.kind is not TableKind.BOXES3D:
        raise LT3DError(f"stage '{stage}': the LiDAR input must be a boxes3d table, got {lidar.kind.value}")
    if not lidar.has("score"):
        raise LT3DError(f"stage '{stage}': the LiDAR table has no 'score' column")


@dataclass(frozen=True, repr=False)
class Pipeline(ComposableStage):
    """Stages applied in order; itself a stage."""

    stages: tuple[Stage, ...] = ()
    name: str = "pipeline"

    def __post_init__(self) -> None:
        object.__setattr__(self, "stages", tuple(self.stages))

    def check_evidence(self, evidence: Evidence) -> None:
        for stage in self.stages:
            if hasattr(stage, "check_evidence"):
                stage.check_evidence(evidence)

    def output_slug(self) -> str:
        slugs = (s.output_slug() if hasattr(s, "output_slug") else slug_text(s.name) for s in self.stages)
        return "+".join(slugs)

    def __call__(self, lidar: Table, evidence: Evidence) -> StageResult:
        self.check_evidence(evidence)  # fail on missing evidence before any work
        table, summaries = lidar, list[StageSummary]()
        for stage in self.stages:
            result = stage(table, evidence)
            table = result.table
            summaries.extend(result.summaries)
        return StageResult(table, tuple(summaries))

    def describe(self) -> list[dict[str, Any]]:
        return [
            {"stage": s.name, "parameters": s.parameters() if hasattr(s, "parameters") else {}} for s in self.stages
        ]

"""The KD-tree multimodal filter (protocol §5).

Keep a LiDAR box iff an RGB detection of its class (any class when class-agnostic) lies within
``radius_m`` of it, in the same sample: BEV (x, y) distance for global-frame tables (nuScenes),
3D distance for ego-frame tables (AV2). Classes outside ``classes`` pass through unchanged; a
filtered class with no RGB detection in a sample loses all its LiDAR boxes there. Scores are
unchanged.

One ``cKDTree`` holds every RGB detection of every sample and class: the (sample, class) group
is an extra coordinate scaled far beyond any radius, so one query answers all groups at once.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from lt3d.errors import LT3DError
from lt3d.fusion.stage import (
    ComposableStage,
    Evidence,
    StageResult,
    StageSummary,
    check_evidence_covers,
    check_lidar,
    check_same_frame,
    class_counts,
    digest_unless,
    slug_text,
)
from lt3d.tables.schema import Frame
from lt3d.tables.table import Table, column_codes, unique_strings

GROUP_SEPARATION_M = 1.0e6  # groups sit this far apart on the extra axis: no radius reaches across


def load_presets() -> dict[str, dict[str, Any]]:
    presets: dict[str, dict[str, Any]] = json.loads(
        resources.files("lt3d.fusion").joinpath("presets", "filter.json").read_text()
    )
    return presets


def check_rgb_is_3d(rgb: Table | None, where: str) -> None:
    """The filter's evidence is RGB **3D** detections; 2D boxes are Rescore's and LateFusion's."""
    from lt3d.tables.schema import TableKind

    if isinstance(rgb, Table) and rgb.kind is TableKind.BOXES2D:
        raise LT3DError(
            f"{where}: the RGB evidence holds 2D boxes; the filter takes RGB 3D detections (a Boxes3D "
            "table, e.g. FCOS3D's); 2D boxes feed Rescore or LateFusion (Evidence.boxes2d)"
        )


@dataclass(frozen=True, repr=False)
class Filter(ComposableStage):
    """KD-tree filter stage.

    Attributes:
        radius_m: keep radius, metres (strict: distance < radius).
        radius_per_class_m: per-class radii overriding ``radius_m``.
        classes: classes filtered; None filters every class, others pass through.
        class_agnostic: an RGB detection of any class counts.
        min_rgb_score: RGB detections scoring below this are ignored.
        use_3d: 3D distance; None decides from the table frame (ego -> 3D, global -> BEV).
    """

    radius_m: float = 2.0
    radius_per_class_m: dict[str, float] = field(default_factory=dict)
    classes: tuple[str, ...] | None = None
    class_agnostic: bool = False
    min_rgb_score: float = 0.0
    use_3d: bool | None = None
    name: str = "filter"

    @classmethod
    def from_preset(cls, preset: str, **overrides: Any) -> Filter:
        presets = load_presets()
        if preset not in presets:
            raise LT3DError(f"unknown filter preset '{preset}'; choose one of {', '.join(presets)}")
        spec = presets[preset]
        params = {"radius_m": spec["radius_m"], "classes": tuple(spec["classes"])}
        params.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**params)

    def __post_init__(self) -> None:
        def number(value: object, what: str) -> None:
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                hint = (
                    " (a SweepResult's best radius is result.best_radius_m)"
                    if type(value).__name__ in ("SweepResult", "method")
                    else ""
                )
                raise LT3DError(f"filter: {what} must be a number of metres, not a {type(value).__name__}{hint}")

        number(self.radius_m, "radius_m")
        if not isinstance(self.radius_per_class_m, dict):
            raise LT3DError(
                f"filter: radius_per_class_m must be a dict class -> metres, not a "
                f"{type(self.radius_per_class_m).__name__}"
            )
        for cls, radius in self.radius_per_class_m.items():
            number(radius, f"radius_per_class_m['{cls}']")
        if isinstance(self.classes, str):
            raise LT3DError(f"filter: classes is a list of class names, not the string {self.classes!r}")
        if self.classes is not None:
            object.__setattr__(self, "classes", tuple(self.classes))
        number(self.min_rgb_score, "min_rgb_score")
        radii = [self.radius_m, *self.radius_per_class_m.values()]
        if any(not np.isfinite(r) and r != np.inf or r < 0 for r in radii):
            raise LT3DError(f"filter radii must be >= 0 (inf allowed), got {radii}")
        if not np.isfinite(self.min_rgb_score):
            raise LT3DError(f"filter: min_rgb_score must be a number, got {self.min_rgb_score}")

    def needs(self) -> tuple[tuple[str, ...], ...]:
        return (("rgb",),)

    def check_evidence(self, evidence: Evidence) -> None:
        super().check_evidence(evidence)
        check_rgb_is_3d(evidence.rgb, "filter")

    def output_slug(self) -> str:
        return f"filter-r{slug_text(float(self.radius_m))}" + digest_unless(self, Filter(radius_m=self.radius_m))

    def describe_classes(self, taxonomy: str | None) -> str:
        """One line: which classes this filter filters (and at what radius) and which pass through."""
        from lt3d.taxonomy import load_taxonomy

        every = list(load_taxonomy(taxonomy).classes) if taxonomy else []
        filtered = list(self.classes) if self.classes is not None else every
        passed = [c for c in every if c not in filtered]
        radius = f"{self.radius_m:g} m" + (
            f" ({len(self.radius_per_class_m)} classes with their own radius)" if self.radius_per_class_m else ""
        )
        what = "every class" if self.classes is None else f"{len(filtered)} classes ({', '.join(filtered)})"
        tail = f"; {len(passed)} pass through unfiltered ({', '.join(passed)})" if passed else ""
        return f"filter: keeps a box only near an RGB detection within {radius}, for {what}{tail}"

    def check_class_names(self, taxonomy: str | None) -> None:
        """Every class the filter names (``classes``, ``radius_per_class_m``) is in the taxonomy:
        a misspelt class would otherwise switch the filter off for nothing, silently.
        """
        if taxonomy is None:
            return
        from lt3d.taxonomy import load_taxonomy

        known = set(load_taxonomy(taxonomy).classes)
        named = set(self.classes or ()) | set(self.radius_per_class_m)
        unknown = sorted(named - known)
        if unknown:
            raise LT3DError(f"filter: class(es) not in taxonomy '{taxonomy}': {', '.join(unknown)}")

    def nearest_rgb_distance(
        self, lidar: Table, rgb: Table, max_radius_m: float = np.inf, rows: np.ndarray | None = None
    ) -> np.ndarray:
        """(N,) distance from each LiDAR box to the nearest eligible RGB detection (inf if none
        within ``max_radius_m``), in the same sample (and class unless class-agnostic).

        ``rows`` (bool mask) limits the query to some LiDAR rows; the others get inf.
        """
        out = np.full(len(lidar), np.inf)
        rows = np.ones(len(lidar), dtype=bool) if rows is None else rows
        if not rows.any() or len(rgb) == 0:
            return out
        use_3d = self.use_3d if self.use_3d is not None else lidar.frame is Frame.EGO
        samples = tuple(unique_strings(lidar, "sample_token"))
        classes = tuple(sorted(unique_strings(lidar, "label")))
        lidar_group, lidar_class = self._groups(lidar, samples, classes)
        lidar_group = lidar_group[rows]
        rgb_group, rgb_class = self._groups(rgb, samples, classes)
        # RGB boxes of samples or classes that no queried LiDAR box has cannot matter.
        eligible = rgb_group >= 0
        if lidar_class is not None and rgb_class is not None and not rows.all():  # not class-agnostic
            queried = np.zeros(len(classes), dtype=bool)  # classes come from the LiDAR table: codes >= 0
            queried[lidar_class[rows]] = True
            eligible &= queried[np.maximum(rgb_class, 0)]  # rows outside the classes are already ineligible
        if self.min_rgb_score > 0:
            eligible &= rgb.col("score").astype(np.float64) >= self.min_rgb_score
        if not eligible.any():
            return out
        cols = ("x", "y", "z") if use_3d else ("x", "y")

        def coords(table: Table, mask: np.ndarray, group: np.ndarray) -> np.ndarray:
            points = np.empty((len(group), len(cols) + 1))  # float64, filled in place
            for i, c in enumerate(cols):
                points[:, i] = table.col(c)[mask]
            np.multiply(group, GROUP_SEPARATION_M, out=points[:, -1])
            return points

        # Unbalanced, non-compact trees build several times faster and query as fast here.
        tree = cKDTree(coords(rgb, eligible, rgb_group[eligible]), balanced_tree=False, compact_nodes=False)
        # A slightly generous bound: the keep decision is made afterwards with a strict "<".
        bound = min(max_radius_m * (1 + 1e-9) + 1e-6, GROUP_SEPARATION_M / 2)
        out[rows], _ = tree.query(coords(lidar, rows, lidar_group), k=1, distance_upper_bound=bound, workers=-1)
        return out

    def _groups(
        self, table: Table, samples: tuple[str, ...], classes: tuple[str, ...]
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """((N,) int64 group per row: sample (x class unless class-agnostic), -1 outside them;
        (N,) int64 class code per row, -1 outside ``classes``, or None when class-agnostic).
        """
        s = column_codes(table, "sample_token", samples)
        if self.class_agnostic:
            return s, None
        c = column_codes(table, "label", classes)
        return np.where((s >= 0) & (c >= 0), s * len(classes) + c, -1), c

    def radii_per_row(self, lidar: Table) -> np.ndarray:
        """(N,) the radius that applies to each LiDAR row; NaN for classes that pass through."""
        names = unique_strings(lidar, "label")
        per_class = np.array([self.radius_per_class_m.get(c, float(self.radius_m)) for c in names], dtype=np.float64)
        if self.classes is not None:
            per_class[~np.isin(np.asarray(names, dtype=object), np.asarray(self.classes, dtype=object))] = np.nan
        return per_class[column_codes(lidar, "label", names)] if len(names) else np.zeros(0)

    def keep_mask(self, lidar: Table, distance: np.ndarray) -> np.ndarray:
        radius = self.radii_per_row(lidar)
        keep: np.ndarray = np.isnan(radius) | (distance < radius)
        return keep

    def __call__(self, lidar: Table, evidence: Evidence) -> StageResult:
        check_lidar(lidar, self.name)
        self.check_evidence(evidence)
        self.check_class_names(lidar.taxonomy)
        rgb = evidence.table("rgb")
        check_same_frame(self.name, lidar, "LiDAR", rgb, "RGB")
        check_evidence_covers(self.name, lidar, rgb, "RGB detections")
        radius = self.radii_per_row(lidar)
        finite = radius[np.isfinite(radius)]
        max_r = float(finite.max()) if len(finite) else 0.0
        if np.isinf(radius).any():
            max_r = np.inf
        filtered = ~np.isnan(radius)
        distance = self.nearest_rgb_distance(lidar, rgb, max_r, rows=filtered)
        keep = ~filtered | (distance < radius)
        summary = StageSummary(self.name, class_counts(lidar, {"kept": keep, "removed": ~keep}))
        return StageResult(self.stamp(lidar.filter(keep), rgb), (summary,))

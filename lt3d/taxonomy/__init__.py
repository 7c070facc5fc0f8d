"""Class taxonomies: class lists, a fine → coarse hierarchy, Many/Medium/Few groups, class ranges.

Taxonomies are data (JSON files in ``lt3d/taxonomy/data``); a user may pass a file of their own with
the same layout. Loading validates the hierarchy: every class exactly once.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from lt3d.errors import LT3DError

BUILTIN_TAXONOMIES = ("nuscenes", "nuscenes-lt3d", "av2")
ROOT_NAME = "object"


@dataclass(frozen=True)
class Taxonomy:
    """A class taxonomy.

    Attributes:
        name: taxonomy name, recorded in table metadata.
        classes: class names in canonical (training label) order.
        parent: fine class -> coarse class.
        groups: group name (Many/Medium/Few) -> member classes; may be empty.
        class_range_m: evaluation range per class, metres.
        range_metric: "bev" (x, y distance to the ego) or "3d" (x, y, z norm in the ego frame).
        category_map: raw dataset category -> class (raw categories not listed are dropped).
        bike_rack_category: raw category of bicycle racks (nuScenes), or None.
    """

    name: str
    classes: tuple[str, ...]
    parent: dict[str, str]
    groups: dict[str, tuple[str, ...]]
    class_range_m: dict[str, float]
    range_metric: str
    category_map: dict[str, str]
    bike_rack_category: str | None = None

    @property
    def coarse_classes(self) -> tuple[str, ...]:
        """Coarse classes in first-appearance order."""
        return tuple(dict.fromkeys(self.parent[c] for c in self.classes))

    def members(self, coarse: str) -> tuple[str, ...]:
        """Fine classes of one coarse class, in canonical order."""
        return tuple(c for c in self.classes if self.parent[c] == coarse)

    def index(self, label: str) -> int:
        return self.classes.index(label)

    def lca_distance(self, a: str, b: str) -> int:
        """0 for the same class, 1 for siblings under one coarse class, 2 otherwise (root only)."""
        if a == b:
            return 0
        return 1 if self.parent[a] == self.parent[b] else 2

    @property
    def lca_matrix(self) -> np.ndarray:
        """(C, C) int8 LCA distances between classes, in ``classes`` order."""
        return _lca_matrix(self)

    def label_codes(self, labels: np.ndarray) -> np.ndarray:
        """Map an array of class names to int32 indices into ``classes``; unknown names give -1."""
        lookup = {c: i for i, c in enumerate(self.classes)}
        uniq, inverse = np.unique(np.asarray(labels, dtype=object).astype(str), return_inverse=True)
        codes = np.array([lookup.get(u, -1) for u in uniq], dtype=np.int32)
        return codes[inverse].reshape(-1) if len(uniq) else np.zeros(0, np.int32)


@cache
def _lca_matrix(tax: Taxonomy) -> np.ndarray:
    parent_idx = np.array([tax.coarse_classes.index(tax.parent[c]) for c in tax.classes])
    same_parent = parent_idx[:, None] == parent_idx[None, :]
    lca = np.where(same_parent, 1, 2).astype(np.int8)
    np.fill_diagonal(lca, 0)
    return lca


def taxonomy_from_dict(spec: dict[str, Any], source: str) -> Taxonomy:
    """Build and validate a taxonomy from its JSON layout; ``source`` names it in error messages."""
    problems = []
    for key in ("name", "classes", "hierarchy"):
        if key not in spec:
            problems.append(f"{source}: missing key '{key}'")
    if problems:
        raise LT3DError(f"invalid taxonomy {source}", problems)
    classes = tuple(spec["classes"])
    if len(set(classes)) != len(classes):
        dup = sorted({c for c in classes if classes.count(c) > 1})
        problems.append(f"{source}: classes listed twice: {', '.join(dup)}")
    parent: dict[str, str] = {}
    for coarse, members in spec["hierarchy"].items():
        for member in members:
            if member in parent:
                problems.append(f"{source}: hierarchy lists class '{member}' twice ({parent[member]}, {coarse})")
            elif member not in classes:
                problems.append(f"{source}: hierarchy class '{member}' (under {coarse}) is not in 'classes'")
            parent[member] = coarse
    missing = [c for c in classes if c not in parent]
    if missing:
        problems.append(f"{source}: hierarchy misses classes: {', '.join(missing)}")
    groups = {g: tuple(m) for g, m in spec.get("groups", {}).items()}
    for g, members in groups.items():
        unknown = [m for m in members if m not in classes]
        if unknown:
            problems.append(f"{source}: group '{g}' has unknown classes: {', '.join(unknown)}")
    ranges = {c: float(r) for c, r in spec.get("class_range_m", {}).items()}
    no_range = [c for c in classes if c not in ranges]
    if no_range:
        problems.append(f"{source}: class_range_m misses classes: {', '.join(no_range)}")
    range_metric = spec.get("range_metric", "bev")
    if range_metric not in ("bev", "3d"):
        problems.append(f"{source}: range_metric must be 'bev' or '3d', got '{range_metric}'")
    catmap = dict(spec.get("category_map", {c: c for c in classes}))
    bad_targets = sorted({v for v in catmap.values() if v not in classes})
    if bad_targets:
        problems.append(f"{source}: category_map maps to unknown classes: {', '.join(bad_targets)}")
    if problems:
        raise LT3DError(f"invalid taxonomy {source}", problems)
    return Taxonomy(
        name=str(spec["name"]),
        classes=classes,
        parent=parent,
        groups=groups,
        class_range_m=ranges,
        range_metric=range_metric,
        category_map=catmap,
        bike_rack_category=spec.get("bike_rack_category"),
    )


# Taxonomy holds dicts, so make it hashable by identity for the cache above.
Taxonomy.__hash__ = object.__hash__  # type: ignore[method-assign]


@cache
def _load_builtin(name: str) -> Taxonomy:
    text = resources.files("lt3d.taxonomy").joinpath("data", f"{name}.json").read_text()
    return taxonomy_from_dict(json.loads(text), f"builtin taxonomy '{name}'")


def load_taxonomy(name_or_path: str | Path) -> Taxonomy:
    """Load a builtin taxonomy by name (``nuscenes``, ``nuscenes-lt3d``, ``av2``) or a JSON file."""
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_TAXONOMIES:
        return _load_builtin(name_or_path)
    path = Path(name_or_path)
    if not path.is_file():
        raise LT3DError(f"unknown taxonomy '{name_or_path}': not one of {', '.join(BUILTIN_TAXONOMIES)} and not a file")
    try:
        spec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LT3DError(f"{path}: not a readable taxonomy JSON file ({exc})") from None
    return taxonomy_from_dict(spec, str(path))


# Preference when several built-in taxonomies contain every label (e.g. only "car" and "truck").
INFERENCE_ORDER = ("nuscenes-lt3d", "nuscenes", "av2")


def infer_taxonomy(labels: Iterable[str], where: str) -> str:
    """The built-in taxonomy whose classes contain every label (``nuscenes-lt3d`` first, then
    ``nuscenes``, then ``av2``), for tables and results files that do not say theirs.

    Raises:
        LT3DError: no built-in taxonomy has them all; names the closest ones and the labels
            each lacks (e.g. 'Car' against 'car').
    """
    found = set(str(x) for x in labels)
    misses = {}
    for name in INFERENCE_ORDER:
        missing = sorted(found - set(_load_builtin(name).classes))
        if not missing:
            return name
        misses[name] = missing
    fewest = min(len(m) for m in misses.values())
    closest = [n for n in INFERENCE_ORDER if len(misses[n]) == fewest]
    detail = "; ".join(
        f"'{n}' lacks {', '.join(misses[n][:8])}" + (" ..." if len(misses[n]) > 8 else "") for n in closest
    )
    raise LT3DError(
        f"{where}: labels fit no built-in taxonomy (closest: {detail}); pass `taxonomy` (a "
        "taxonomy file) if the labels are your own"
    )


def derive_groups(
    instance_counts: dict[str, int], many_min: int = 50_000, few_max: int = 5_000
) -> dict[str, tuple[str, ...]]:
    """Many/Medium/Few split from training-set instance counts (LT3D thresholds: >50k, 5k-50k, <5k)."""
    groups: dict[str, list[str]] = {"Many": [], "Medium": [], "Few": []}
    for cls, n in instance_counts.items():
        key = "Many" if n > many_min else ("Few" if n < few_max else "Medium")
        groups[key].append(cls)
    return {k: tuple(v) for k, v in groups.items()}


def builtin_spec(name: str) -> dict[str, Any]:
    """A built-in taxonomy's JSON layout (the dict ``taxonomy_from_dict`` takes)."""
    if name not in BUILTIN_TAXONOMIES:
        raise LT3DError(f"unknown built-in taxonomy '{name}' (one of {', '.join(BUILTIN_TAXONOMIES)})")
    result: dict[str, Any] = json.loads(resources.files("lt3d.taxonomy").joinpath("data", f"{name}.json").read_text())
    return result


def with_derived_groups(name: str, counts: dict[str, int], source: str) -> dict[str, Any]:
    """The built-in taxonomy ``name`` with Many/Medium/Few derived from ``counts`` (GT boxes per
    class of a training split, ``derive_groups``' thresholds); every class is in a group (a class
    without boxes is Few). Checked by building it.
    """
    spec = builtin_spec(name)
    full = {c: int(counts.get(c, 0)) for c in spec["classes"]}
    spec["groups"] = {g: list(members) for g, members in derive_groups(full).items()}
    spec["description"] = f"{spec.get('description', name)} Many/Medium/Few derived from {source}: " + ", ".join(
        f"{c} {n}" for c, n in full.items()
    )
    taxonomy_from_dict(spec, f"derived taxonomy of {name}")
    return spec


def class_mapping(source: Taxonomy, target: Taxonomy) -> dict[str, str]:
    """Each ``source`` class that maps onto exactly one ``target`` class through the raw dataset
    categories both taxonomies map (e.g. nuScenes-LT3D ``adult``, ``child``, ``police_officer`` ->
    nuScenes ``pedestrian``). A class whose categories reach no target class, or several, is left
    out (``stroller`` and ``emergency_vehicle`` have no nuScenes detection class).
    """
    reached: dict[str, set[str | None]] = {c: set() for c in source.classes}
    for raw, cls in source.category_map.items():
        reached[cls].add(target.category_map.get(raw))
    return {c: one for c, t in reached.items() if len(t) == 1 for one in t if one is not None}

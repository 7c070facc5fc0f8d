"""Evaluation protocols as data: ``configs/<protocol>.json``, loaded into a frozen ``EvalConfig``."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from lt3d.errors import LT3DError
from lt3d.taxonomy import Taxonomy, load_taxonomy

PROTOCOLS = ("nuscenes", "nuscenes-lt3d", "av2-lt3d")
TP_METRICS = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation protocol.

    Attributes:
        name: protocol name.
        taxonomy: the classes evaluated, their hierarchy, groups and ranges.
        class_range_m: per-class evaluation range, metres (BEV or 3D per ``taxonomy.range_metric``).
        dist_ths_m: matching thresholds on the centre distance, metres.
        dist_th_tp_m: threshold whose matches give the TP errors.
        min_recall, min_precision: nuScenes AP clipping (stock 0.1; LT3D 0).
        max_boxes_per_sample: input limit per sample (None: no limit).
        mean_ap_weight: NDS weight of mAP.
        lca_levels: hierarchical AP levels computed (0 is the standard AP).
        confusion: compute within-superclass confusion matrices.
        distance: "bev" (x, y) or "3d" (x, y, z) centre distance for matching.
        tp_nan: class -> TP metrics reported as NaN (nuScenes: cone and barrier rules).
        orient_period_pi: classes whose orientation error has period pi.
        points_filter: drop GT with zero lidar+radar points.
        bike_rack_filter: drop bicycle/motorcycle boxes inside a bike rack.
        ap_interp: "nuscenes" (100 recall points above min_recall) or "av2-hierarchy" (101 points incl. 0).
        av2_metrics: also compute the AV2 devkit's AP/ATE/ASE/AOE/CDS.
        av2_max_dets_per_class: AV2 detections kept per class per sweep.
    """

    name: str
    taxonomy: Taxonomy
    class_range_m: dict[str, float]
    dist_ths_m: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp_m: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int | None = 500
    mean_ap_weight: float = 5.0
    lca_levels: tuple[int, ...] = (0,)
    confusion: bool = False
    distance: str = "bev"
    tp_nan: dict[str, tuple[str, ...]] = field(default_factory=dict)
    orient_period_pi: tuple[str, ...] = ()
    points_filter: bool = True
    bike_rack_filter: bool = True
    ap_interp: str = "nuscenes"
    av2_metrics: bool = False
    av2_max_dets_per_class: int = 100

    @property
    def class_names(self) -> tuple[str, ...]:
        return self.taxonomy.classes

    def serialize(self) -> dict[str, Any]:
        """The ``cfg`` block of metrics_summary.json (devkit key names where they exist)."""
        return {
            "name": self.name,
            "taxonomy": self.taxonomy.name,
            "class_range": self.class_range_m,
            "dist_fcn": "center_distance" if self.distance == "bev" else "center_distance_3d",
            "dist_ths": list(self.dist_ths_m),
            "dist_th_tp": self.dist_th_tp_m,
            "min_recall": self.min_recall,
            "min_precision": self.min_precision,
            "max_boxes_per_sample": self.max_boxes_per_sample,
            "mean_ap_weight": self.mean_ap_weight,
            "lca_levels": list(self.lca_levels),
            "ap_interp": self.ap_interp,
        }


def _check_ranges(ranges: dict[str, float], what: str) -> None:
    """Evaluation ranges are distances: positive, inf for no limit (NaN would silently drop every box)."""
    bad = [f"{c}={v}" for c, v in ranges.items() if not float(v) > 0]
    if bad:
        raise LT3DError(f"{what} must be > 0 m (inf for no limit), got {', '.join(bad)}")


# The nuScenes devkit's config keys (its detection_cvpr_2019.json, and what ``serialize`` writes
# into metrics_summary.json's "cfg") -> EvalConfig fields, so that either file reads back.
DEVKIT_KEYS = {"class_range": "class_range_m", "dist_ths": "dist_ths_m", "dist_th_tp": "dist_th_tp_m"}
DEVKIT_DIST_FCN = {"center_distance": "bev", "center_distance_3d": "3d"}


def _devkit_names(spec: dict[str, Any], source: str) -> dict[str, Any]:
    spec = dict(spec)
    for devkit, ours in DEVKIT_KEYS.items():
        if devkit in spec:
            if ours in spec and spec[ours] != spec[devkit]:
                raise LT3DError(f"{source}: both '{devkit}' and '{ours}' are given, with different values")
            spec[ours] = spec.pop(devkit)
    if "dist_fcn" in spec:
        fcn = spec.pop("dist_fcn")
        if fcn not in DEVKIT_DIST_FCN:
            raise LT3DError(f"{source}: dist_fcn must be one of {', '.join(DEVKIT_DIST_FCN)}, got {fcn!r}")
        spec["distance"] = DEVKIT_DIST_FCN[fcn]
    return spec


def _finite(value: object, low: float, what: str, source: str, strict: bool = False) -> None:
    ok = (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and value < float("inf")
        and (value > low if strict else value >= low)
    )
    if not ok:
        raise LT3DError(f"{source}: {what} must be a finite number {'>' if strict else '>='} {low:g}, got {value!r}")


def _check_values(kwargs: dict[str, Any], source: str) -> None:
    """Numbers of a user config that would otherwise fail deep in the matching, or silently."""
    ths = kwargs.get("dist_ths_m", (0.5,))
    if not ths:
        raise LT3DError(f"{source}: dist_ths_m needs at least one threshold")
    for th in ths:
        _finite(th, 0, "every dist_ths_m threshold", source, strict=True)
    if "dist_th_tp_m" in kwargs:
        _finite(kwargs["dist_th_tp_m"], 0, "dist_th_tp_m", source, strict=True)
    if "mean_ap_weight" in kwargs:
        _finite(kwargs["mean_ap_weight"], 0, "mean_ap_weight", source)
    boxes = kwargs.get("max_boxes_per_sample")
    if boxes is not None and (not isinstance(boxes, int) or isinstance(boxes, bool) or boxes < 1):
        raise LT3DError(f"{source}: max_boxes_per_sample must be an integer >= 1 or null, got {boxes!r}")
    if kwargs.get("distance", "bev") not in ("bev", "3d"):
        raise LT3DError(f"{source}: distance must be 'bev' or '3d', got {kwargs['distance']!r}")


def _from_spec(spec: dict[str, Any], source: str, taxonomy: Taxonomy | None = None) -> EvalConfig:
    spec = _devkit_names(spec, source)
    known = set(EvalConfig.__dataclass_fields__) - {"taxonomy", "class_range_m"}
    unknown = sorted(set(spec) - known - {"taxonomy", "class_range_m"})
    if unknown:
        raise LT3DError(f"{source}: unknown config keys: {', '.join(unknown)}")
    tax = taxonomy or load_taxonomy(spec.get("taxonomy", "nuscenes-lt3d"))
    ranges = dict(tax.class_range_m)
    ranges.update({k: float(v) for k, v in spec.get("class_range_m", {}).items()})
    bad = sorted(set(ranges) - set(tax.classes))
    if bad:
        raise LT3DError(f"{source}: class_range_m has classes not in taxonomy '{tax.name}': {', '.join(bad)}")
    _check_ranges(ranges, f"{source}: class_range_m")
    kwargs = {k: spec[k] for k in known if k in spec}
    _check_types(kwargs, source)
    for key in ("dist_ths_m", "lca_levels", "orient_period_pi"):
        if key in kwargs:
            kwargs[key] = tuple(kwargs[key])
    if "tp_nan" in kwargs:
        kwargs["tp_nan"] = {k: tuple(v) for k, v in kwargs["tp_nan"].items()}
    if any(level not in (0, 1, 2) for level in kwargs.get("lca_levels", (0,))):
        raise LT3DError(f"{source}: lca_levels must be a subset of 0, 1, 2")
    if 0 not in kwargs.get("lca_levels", (0,)):
        raise LT3DError(f"{source}: lca_levels must include 0 (the standard AP)")
    if not 0 <= kwargs.get("min_recall", 0.1) <= 1 or not 0 <= kwargs.get("min_precision", 0.1) < 1:
        raise LT3DError(f"{source}: min_recall must be in [0, 1] and min_precision in [0, 1)")
    _check_values(kwargs, source)
    return EvalConfig(taxonomy=tax, class_range_m=ranges, **kwargs)


_NUMBER = (int, float)
# key -> (what it must be, the check): a hand-written config is checked before it is used, so a
# wrong type is one line naming the key, not a traceback from a comparison deep inside.
_KEY_TYPES: dict[str, tuple[str, Callable[[Any], bool]]] = {
    "name": ("a string", lambda v: isinstance(v, str)),
    # its values, dist_th_tp_m, mean_ap_weight and max_boxes_per_sample: _check_values
    "dist_ths_m": ("a list of numbers", lambda v: isinstance(v, (list, tuple))),
    "min_recall": ("a number", lambda v: _is_number(v)),
    "min_precision": ("a number", lambda v: _is_number(v)),
    "lca_levels": (
        "a list of whole numbers",
        lambda v: isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in v),
    ),
    "confusion": ("true or false", lambda v: isinstance(v, bool)),
    "distance": ("a string (bev or 3d)", lambda v: isinstance(v, str)),
    "tp_nan": (
        "an object of class -> list of metric names",
        lambda v: (
            isinstance(v, dict)
            and all(
                isinstance(k, str) and isinstance(x, list) and all(isinstance(m, str) for m in x) for k, x in v.items()
            )
        ),
    ),
    "orient_period_pi": ("a list of class names", lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v)),
    "points_filter": ("true or false", lambda v: isinstance(v, bool)),
    "bike_rack_filter": ("true or false", lambda v: isinstance(v, bool)),
    "ap_interp": ("a string", lambda v: isinstance(v, str)),
    "av2_metrics": ("true or false", lambda v: isinstance(v, bool)),
    "av2_max_dets_per_class": ("a whole number", lambda v: isinstance(v, int) and not isinstance(v, bool)),
}


def _is_number(value: object) -> bool:
    return isinstance(value, _NUMBER) and not isinstance(value, bool)


def _check_types(kwargs: dict[str, Any], source: str) -> None:
    for key, value in kwargs.items():
        expected = _KEY_TYPES.get(key)
        if expected is not None and not expected[1](value):
            raise LT3DError(f"{source}: '{key}' must be {expected[0]}, got {value!r}")


def load_config(
    protocol: str = "nuscenes-lt3d",
    config_file: str | Path | None = None,
    class_range_m: dict[str, float] | None = None,
    taxonomy: str | Path | None = None,
) -> EvalConfig:
    """A protocol's config, optionally overridden by a user JSON file, class ranges or a taxonomy."""
    if protocol not in PROTOCOLS:
        raise LT3DError(f"unknown protocol '{protocol}'; choose one of {', '.join(PROTOCOLS)}")
    spec = json.loads(resources.files("lt3d.eval").joinpath("configs", f"{protocol}.json").read_text())
    source = f"protocol {protocol}"
    if config_file is not None:
        path = Path(config_file)
        try:
            user = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise LT3DError(f"{path}: not a readable config JSON ({exc})") from None
        if not isinstance(user, dict):
            raise LT3DError(f"{path}: a config JSON is an object of config keys, not a JSON {type(user).__name__}")
        source = str(path)
        spec.update(_devkit_names(user, source))
    tax = load_taxonomy(taxonomy) if taxonomy is not None else None
    cfg = _from_spec(spec, source, tax)
    if class_range_m:
        bad = sorted(set(class_range_m) - set(cfg.class_names))
        if bad:
            raise LT3DError(f"class ranges given for classes not in '{cfg.taxonomy.name}': {', '.join(bad)}")
        _check_ranges(class_range_m, "class ranges")
        cfg = replace(cfg, class_range_m={**cfg.class_range_m, **class_range_m})
    return cfg


def as_config(protocol: object, where: str) -> EvalConfig:
    """A protocol name ("nuscenes", "nuscenes-lt3d", "av2-lt3d") or an ``EvalConfig`` as an
    ``EvalConfig``; anything else is an LT3DError saying what ``where`` accepts.
    """
    if isinstance(protocol, EvalConfig):
        return protocol
    if isinstance(protocol, str):
        return load_config(protocol)
    raise LT3DError(
        f"{where}: the protocol is a name ({', '.join(PROTOCOLS)}) or an EvalConfig from "
        f"lt3d.eval.load_config, not a {type(protocol).__name__}"
    )

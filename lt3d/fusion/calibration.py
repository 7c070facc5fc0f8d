"""Per-class score calibration for late fusion: the data, its JSON file, and the overlap guard.

A calibration says, per class, how much to trust each modality's score before the Bayesian rule
combines them: ``c`` scales the 2D detector's score (the LT3D late-fusion follow-up's factor),
``p`` is the prior of the rule, and optional Platt coefficients map a raw score to a probability
(``sigmoid(slope * logit(score) + intercept)``) for the 2D and the 3D score. It records the
samples it was fitted on, so that fusing those samples again (tuning on the evaluation split)
can be refused.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, cast

import numpy as np

from lt3d.errors import LT3DError
from lt3d.tables.provenance import samples_digest as samples_digest  # re-exported: calibrate, tests

FORMAT = "lt3d-latefusion-calibration/1"
PROB_EPS = 1e-6


def _sigmoid(x: np.ndarray) -> np.ndarray:
    out: np.ndarray = 1.0 / (1.0 + np.exp(-x))
    return out


def logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=np.float64), PROB_EPS, 1 - PROB_EPS)
    out: np.ndarray = np.log(p / (1 - p))
    return out


def _coefficients(value: Any) -> tuple[float, float] | None:
    """A JSON Platt pair ``[a, b]`` (``a * logit(s) + b``), or None; its length and values are
    ``ClassCalibration``'s to check (one line naming the class).
    """
    return None if value is None else cast("tuple[float, float]", tuple(map(float, value)))


@dataclass(frozen=True)
class ClassCalibration:
    """One class's calibration.

    Attributes:
        c: factor on the 2D score (used when ``platt_2d`` is None).
        p: prior probability of the Bayesian rule, in (0, 1).
        platt_2d, platt_3d: (slope, intercept) of a logistic map of the score's logit, or None
            (2D: ``c * s2``; 3D: the raw score).
    """

    c: float = 1.0
    p: float = 0.1
    platt_2d: tuple[float, float] | None = None
    platt_3d: tuple[float, float] | None = None


@dataclass(frozen=True)
class Calibration:
    """Per-class calibration of a (LiDAR detector, 2D detector) pair.

    Attributes:
        taxonomy: the taxonomy of both tables' labels.
        classes: class -> its calibration (every class that may be matched must be present).
        method: how it was made ("preset:lt3d-lf", "coordinate", "platt").
        samples: the calibration split's sample tokens (empty for a published preset).
        samples_sha256: their digest (:func:`samples_digest`).
        source: where it was read from (for provenance), not saved.
        rule: the late-fusion preset whose rule it calibrates ("lt3d-lf", "lt3d-lf-ijcv"):
            ``LateFusion.from_calibration`` builds that rule with it.
        lidar_thresholds: per-class LiDAR score thresholds fitted (or published) with it; they set
            the stage's ``min_lidar_score_per_class``.
    """

    taxonomy: str
    classes: dict[str, ClassCalibration]
    method: str
    samples: tuple[str, ...] = ()
    samples_sha256: str = ""
    source: str = field(default="", compare=False)
    rule: str = "lt3d-lf"
    lidar_thresholds: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, cal in self.classes.items():
            if not (np.isfinite(cal.c) and cal.c >= 0):
                raise LT3DError(f"calibration: class {name}: c must be a finite number >= 0, got {cal.c}")
            if not 0 < cal.p < 1:
                raise LT3DError(f"calibration: class {name}: prior p must be in (0, 1), got {cal.p}")
            for key in ("platt_2d", "platt_3d"):
                coef = getattr(cal, key)
                if coef is not None and (len(coef) != 2 or not np.isfinite(coef).all()):
                    raise LT3DError(
                        f"calibration: class {name}: {key} must be two finite numbers (slope, "
                        f"intercept), got {list(coef)}"
                    )
        for name, value in self.lidar_thresholds.items():
            if not (np.isfinite(value) and 0 <= value < 1):
                raise LT3DError(f"calibration: class {name}: LiDAR threshold must be in [0, 1), got {value}")
        if self.rule not in load_latefusion_presets():
            raise LT3DError(
                f"calibration: rule '{self.rule}' is not a late-fusion preset ({', '.join(load_latefusion_presets())})"
            )

    @classmethod
    def from_preset(cls, name: str) -> Calibration:
        presets = load_latefusion_presets()
        if name not in presets:
            raise LT3DError(f"unknown late-fusion preset '{name}'; choose one of {', '.join(presets)}")
        spec = presets[name]
        return cls(
            taxonomy=spec["taxonomy"],
            method=f"preset:{name}",
            source=f"preset:{name}",
            rule=name,
            classes={k: ClassCalibration(c=float(v), p=float(spec["p"])) for k, v in spec["c"].items()},
        )

    @classmethod
    def read(cls, path: str | Path) -> Calibration:
        path = Path(path)
        try:
            spec = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise LT3DError(f"{path}: not a readable calibration JSON ({exc})") from None
        if not isinstance(spec, dict) or spec.get("format") != FORMAT:
            raise LT3DError(f"{path}: not an lt3d late-fusion calibration (expected format '{FORMAT}')")
        try:
            classes = {
                str(k): ClassCalibration(
                    c=float(v.get("c", 1.0)),
                    p=float(v.get("p", 0.1)),
                    platt_2d=_coefficients(v.get("platt_2d")),
                    platt_3d=_coefficients(v.get("platt_3d")),
                )
                for k, v in spec["classes"].items()
            }
            samples = tuple(str(s) for s in spec.get("samples", []))
            thresholds = {str(k): float(v) for k, v in (spec.get("lidar_thresholds") or {}).items()}
            cal = cls(
                taxonomy=str(spec["taxonomy"]),
                classes=classes,
                method=str(spec.get("method", "")),
                samples=samples,
                samples_sha256=str(spec.get("samples_sha256", "")),
                source=str(path),
                rule=str(spec.get("rule", "lt3d-lf")),
                lidar_thresholds=thresholds,
            )
        except LT3DError as exc:
            raise LT3DError(f"{path}: {exc}") from None
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise LT3DError(f"{path}: malformed calibration ({type(exc).__name__}: {exc})") from None
        if samples and cal.samples_sha256 != samples_digest(samples):
            raise LT3DError(f"{path}: samples_sha256 does not match its sample list (edited by hand?)")
        if not samples and not cal.method.startswith("preset:"):
            # Fail closed: a fitted calibration that lists no samples cannot prove it was fitted
            # off the evaluated split (an emptied list would switch the overlap guard off).
            raise LT3DError(
                f"{path}: a '{cal.method or 'fitted'}' calibration that records no samples (emptied by "
                "hand?); refit it with lt3d-fuse calibrate"
            )
        return cal

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "taxonomy": self.taxonomy,
            "method": self.method,
            "rule": self.rule,
            "lidar_thresholds": dict(self.lidar_thresholds),
            "classes": {
                k: {
                    "c": v.c,
                    "p": v.p,
                    "platt_2d": list(v.platt_2d) if v.platt_2d else None,
                    "platt_3d": list(v.platt_3d) if v.platt_3d else None,
                }
                for k, v in self.classes.items()
            },
            "num_samples": len(self.samples),
            "samples_sha256": self.samples_sha256,
            "samples": list(self.samples),
        }

    def with_class(self, name: str, **changes: Any) -> Calibration:
        return replace(self, classes={**self.classes, name: replace(self.classes[name], **changes)})

    def summary(self) -> dict[str, Any]:
        """What provenance records: method, source, the digest and size of the calibration split."""
        return {
            "method": self.method,
            "source": self.source,
            "taxonomy": self.taxonomy,
            "rule": self.rule,
            "num_samples": len(self.samples),
            "samples_sha256": self.samples_sha256,
        }

    def require_classes(self, labels: Iterable[str], what: str) -> None:
        missing = sorted(set(labels) - set(self.classes))
        if missing:
            raise LT3DError(
                f"the calibration ({self.source or self.method}) lacks class(es) {', '.join(missing)} "
                f"that the {what} use"
            )

    def arrays(self, classes: list[str]) -> dict[str, np.ndarray]:
        """Per-class arrays in ``classes`` order (NaN Platt coefficients where none)."""
        cal = [self.classes.get(c, ClassCalibration()) for c in classes]
        nan2 = (np.nan, np.nan)
        return {
            "c": np.array([k.c for k in cal]),
            "p": np.array([k.p for k in cal]),
            "platt_2d": np.array([k.platt_2d or nan2 for k in cal], dtype=np.float64).reshape(-1, 2),
            "platt_3d": np.array([k.platt_3d or nan2 for k in cal], dtype=np.float64).reshape(-1, 2),
        }


def calibrated(
    score: np.ndarray, label: np.ndarray, factor: np.ndarray | None, platt: np.ndarray, clip: bool = True
) -> np.ndarray:
    """A modality's probability per row: Platt where the row's class has coefficients, else
    ``factor[label] * score`` (or the score itself when ``factor`` is None), clipped to
    [0, 1 - 1e-6] unless ``clip`` is False (the IJCV release's rule: ``c * s`` may exceed 1).
    """
    score = np.asarray(score, dtype=np.float64)
    out = score * factor[label] if factor is not None else score.copy()
    coef = platt[label]
    has = np.isfinite(coef[:, 0])
    if has.any():
        out[has] = _sigmoid(coef[has, 0] * logit(score[has]) + coef[has, 1])
    return np.clip(out, 0.0, 1.0 - PROB_EPS) if clip else out


def bayes_fuse(a: np.ndarray, b: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """The follow-up's calibrated Bayesian rule for two independent detectors' probabilities:
    (a*b/p) / (a*b/p + (1-a)(1-b)/(1-p)). ``a``, ``b`` must lie in [0, 1).
    """
    num = a * b / prior
    fused: np.ndarray = num / (num + (1 - a) * (1 - b) / (1 - prior))
    return fused


def load_latefusion_presets() -> dict[str, dict[str, Any]]:
    presets: dict[str, dict[str, Any]] = json.loads(
        resources.files("lt3d.fusion").joinpath("presets", "latefusion.json").read_text()
    )
    return presets

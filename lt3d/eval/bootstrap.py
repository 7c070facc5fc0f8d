"""The scene bootstrap: how much of a figure is the luck of which scenes (and so which objects)
the evaluated split holds.

Keyframes of one scene share their objects, so the unit of resampling is the **scene**: a
replicate draws as many scenes as the split has, with replacement, and scores the split made of
them (a scene drawn k times counts k times). Matching is per sample, so a drawn scene's
predictions keep their TP/FP flags and errors: the match is made once, and each replicate is a
weighted pass over the already-ranked predictions (``lt3d.eval.bootstrap_kernels``), equal to
scoring the replicate's tables with the plain evaluator (tested against exactly that).

Intervals are percentile intervals of the replicates (``level`` 0.95: the 2.5th and 97.5th
percentiles, numpy's linear rule). Paired comparisons (``lt3d.eval.compare``) score two tables
under the same draws.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lt3d.tables.table import Table

import warnings
from dataclasses import dataclass

import numpy as np

from lt3d.errors import LT3DError
from lt3d.eval.accumulate import N_RECALL_POINTS
from lt3d.eval.config import TP_METRICS, EvalConfig
from lt3d.eval.inputs import EvalInputs
from lt3d.eval.metrics import MatchedPredictions, tp_error_arrays

UNIT = "scene"
DEFAULT_LEVEL = 0.95
# A group whose classes hold fewer distinct objects than this gets a note beside its interval:
# the interval then says which scenes hold those few objects more than how well a class is detected.
MIN_GROUP_OBJECTS = 10
MAX_REPLICATES = 1_000_000


def check_bootstrap_options(replicates: int, level: float, seed: int) -> None:
    """Refuse bad options before any work (library names: ``bootstrap``, ``ci``, ``seed``)."""
    if (
        isinstance(replicates, bool)
        or not isinstance(replicates, (int, np.integer))
        or not (0 <= replicates <= MAX_REPLICATES)
    ):
        raise LT3DError(f"bootstrap: expected a whole number of replicates in 0..{MAX_REPLICATES}, got {replicates!r}")
    if not isinstance(level, (float, int)) or not 0 < float(level) < 1:
        raise LT3DError(f"ci: expected a confidence level strictly between 0 and 1 (e.g. 0.95), got {level!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise LT3DError(f"seed: expected a whole number in 0 .. 2^63-1, got {seed!r}")


@dataclass(frozen=True)
class SceneDraws:
    """``counts[r, s]``: how many times replicate r drew scene ``scenes[s]`` (each row sums to the
    number of scenes). The draws depend only on the sorted scene names, the replicate count and
    the seed, so two evaluations of one split share them.
    """

    scenes: tuple[str, ...]
    counts: np.ndarray
    seed: int

    @classmethod
    def draw(cls, scenes: tuple[str, ...], replicates: int, seed: int) -> SceneDraws:
        names = tuple(sorted(set(scenes)))
        n = len(names)
        picks = np.random.default_rng(seed).integers(0, n, size=(replicates, n)) if n else np.zeros((replicates, 0))
        counts = np.zeros((replicates, n), np.int64)
        np.add.at(counts, (np.repeat(np.arange(replicates), n), picks.ravel().astype(np.int64)), 1)
        return cls(names, counts, int(seed))

    @property
    def replicates(self) -> int:
        return int(self.counts.shape[0])


def sample_scenes(inputs: EvalInputs, scene_of_sample: dict[str, str], draws: SceneDraws) -> np.ndarray:
    """(S,) index into ``draws.scenes`` of each evaluated sample."""
    index = {s: i for i, s in enumerate(draws.scenes)}
    return np.array([index[scene_of_sample[t]] for t in inputs.sample_tokens], dtype=np.int64)


def scene_of_samples(frames: Table | None, sample_tokens: tuple[str, ...]) -> dict[str, str]:
    """Sample token -> scene name from a Frames table's ``scene`` column (refused without one)."""
    if frames is None or not frames.has("scene"):
        raise LT3DError(
            "bootstrap resamples scenes: it needs the frames table with its 'scene' column (frames.parquet of a GT_DIR)"
        )
    tokens = frames.col("sample_token").astype(str)
    scenes = frames.col("scene").astype(str)
    mapping = dict(zip(tokens.tolist(), scenes.tolist()))
    missing = [t for t in sample_tokens if t not in mapping]
    if missing:
        raise LT3DError(f"bootstrap: {len(missing)} evaluated sample(s) have no scene in the frames table")
    return mapping


@dataclass(frozen=True)
class Replicates:
    """Per-replicate figures of one evaluation under one set of draws.

    Attributes:
        class_ap: (R, L, C) AP per class, mean over the thresholds, per LCA level (``levels``).
        groups: group -> (R, L) mean over the group's classes that have GT in the replicate
            (NaN where none has); "All" included.
        groups_ap0: group -> (R, L) the devkit's rule (a class without GT counts 0).
        mean_ap: (R,) LCA 0 mAP over all classes (the devkit's rule).
        nd_score: (R,) NDS.
        num_gt: (R, C) GT boxes per class in the replicate.
    """

    draws: SceneDraws
    levels: tuple[int, ...]
    classes: tuple[str, ...]
    class_ap: np.ndarray
    groups: dict[str, np.ndarray]
    groups_ap0: dict[str, np.ndarray]
    mean_ap: np.ndarray
    nd_score: np.ndarray
    num_gt: np.ndarray


def _segments(
    inputs: EvalInputs, cfg: EvalConfig, matched: MatchedPredictions, scene_of_pred: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Concatenated (code, score) of every (level, class, threshold) ranked list (code: scene * 2 +
    is_tp, as the kernels read it), with the segment bounds and classes, in (level, class,
    threshold) order.
    """
    n_cls, n_th = len(cfg.class_names), len(cfg.dist_ths_m)
    pred = inputs.pred
    parts_tp, parts_score, parts_scene = [], [], []
    lo = np.zeros((len(matched.levels), n_cls, n_th), np.int64)
    hi = np.zeros_like(lo)
    offset = 0
    for li, level in enumerate(matched.levels):
        for t in range(n_th):
            kept = np.flatnonzero(~matched.ignored(slice(None), t, level))
            bounds = np.searchsorted(pred.label[kept], np.arange(n_cls + 1))  # kept rows stay class-sorted
            lo[li, :, t] = offset + bounds[:-1]
            hi[li, :, t] = offset + bounds[1:]
            parts_tp.append(matched.match[t, kept] >= 0)
            parts_score.append(pred.score[kept])
            parts_scene.append(scene_of_pred[kept])
            offset += len(kept)
    seg_class = np.broadcast_to(np.arange(n_cls)[None, :, None], lo.shape).ravel().astype(np.int64)
    code = _codes(np.concatenate(parts_scene), np.concatenate(parts_tp))
    return code, np.concatenate(parts_score), lo.ravel(), hi.ravel(), seg_class


def _codes(scene: np.ndarray, is_tp: np.ndarray) -> np.ndarray:
    code: np.ndarray = (scene.astype(np.int32) << 1) | is_tp.astype(np.int32)
    return code


def _tp_errors(
    inputs: EvalInputs,
    cfg: EvalConfig,
    matched: MatchedPredictions,
    counts: np.ndarray,
    npos_w: np.ndarray,
    scene_of_pred: np.ndarray,
    x_grid: np.ndarray,
) -> np.ndarray:
    """(R, C, M) TP errors per replicate (NaN where the protocol says so)."""
    from lt3d.eval.bootstrap_kernels import segment_tp_errors

    pred, t = inputs.pred, matched.tp_col
    n_cls = len(cfg.class_names)
    is_tp = matched.match[t] >= 0
    errors = np.full((len(pred), len(TP_METRICS)), np.nan)
    bounds = np.searchsorted(pred.label, np.arange(n_cls + 1))
    for c, name in enumerate(cfg.class_names):
        rows = np.flatnonzero(is_tp[bounds[c] : bounds[c + 1]]) + bounds[c]
        arrays = tp_error_arrays(inputs, matched, rows, name, cfg, t)
        for m, metric in enumerate(TP_METRICS):
            errors[rows, m] = arrays[metric]
    first = round(100 * cfg.min_recall) + 1
    code = _codes(scene_of_pred, is_tp)
    out = _in_threads(
        lambda part, part_npos: segment_tp_errors(
            code,
            pred.score,
            errors,
            bounds[:-1].copy(),
            bounds[1:].copy(),
            np.arange(n_cls),
            part,
            part_npos,
            x_grid,
            first,
        ),
        counts,
        npos_w,
    )
    for c, name in enumerate(cfg.class_names):
        for m, metric in enumerate(TP_METRICS):
            if metric in cfg.tp_nan.get(name, ()):
                out[:, c, m] = np.nan
    return out


def _in_threads(
    kernel: Callable[[np.ndarray, np.ndarray], np.ndarray], counts: np.ndarray, npos_w: np.ndarray
) -> np.ndarray:
    """``kernel(counts, npos_w)`` over blocks of replicates in threads, one block a CPU (the
    kernels release the GIL; replicates are independent), concatenated in order.
    """
    from lt3d.parallel import usable_cpus

    n = counts.shape[0]
    chunks = max(1, min(usable_cpus(), n // 16))
    if chunks == 1:
        return kernel(counts, npos_w)
    from concurrent.futures import ThreadPoolExecutor

    edges = [n * i // chunks for i in range(chunks + 1)]
    with ThreadPoolExecutor(chunks) as pool:
        parts = pool.map(lambda lo, hi: kernel(counts[lo:hi], npos_w[lo:hi]), edges[:-1], edges[1:])
        return np.concatenate(list(parts))


def _group_figures(
    class_ap: np.ndarray, num_gt: np.ndarray, cfg: EvalConfig
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Group -> (R, L) means as ``lt3d.eval.evaluate``'s groups (classes with GT in the replicate)
    and groups_ap0 (every class of the group).
    """
    has_gt = (num_gt > 0)[:, None, :]  # (R, 1, C)
    groups, groups_ap0 = {}, {}
    for group, members in [*cfg.taxonomy.groups.items(), ("All", cfg.class_names)]:
        idx = np.array([cfg.taxonomy.index(c) for c in members], dtype=np.int64)
        ap, counted = class_ap[:, :, idx], np.broadcast_to(has_gt[:, :, idx], class_ap[:, :, idx].shape)
        n = counted.sum(axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            groups[group] = np.where(n > 0, np.where(counted, ap, 0.0).sum(axis=2) / np.maximum(n, 1), np.nan)
        groups_ap0[group] = ap.mean(axis=2) if len(idx) else np.full(class_ap.shape[:2], np.nan)
    return groups, groups_ap0


def scene_bootstrap(
    inputs: EvalInputs, cfg: EvalConfig, matched: MatchedPredictions, draws: SceneDraws, sample_scene: np.ndarray
) -> Replicates:
    """Every replicate's figures from one match.

    Args:
        inputs: the plain evaluation's inputs.
        cfg: its configuration.
        matched: its matched predictions, with TP errors.
        draws: the scene draws.
        sample_scene: (S,) index into ``draws.scenes`` of each evaluated sample.
    """
    from lt3d.eval.bootstrap_kernels import segment_aps

    n_cls, n_th, n_lev = len(cfg.class_names), len(cfg.dist_ths_m), len(matched.levels)
    counts = draws.counts
    gt_scene = sample_scene[inputs.gt.sample]
    per_scene = np.zeros((n_cls, len(draws.scenes)))
    np.add.at(per_scene, (inputs.gt.label.astype(np.int64), gt_scene), 1)
    npos_w = counts @ per_scene.T  # (R, C) weighted GT counts: whole numbers in float64
    scene_of_pred = sample_scene[inputs.pred.sample]
    x_grid = np.linspace(0, 1, N_RECALL_POINTS)
    code, score, lo, hi, seg_class = _segments(inputs, cfg, matched, scene_of_pred)
    if cfg.ap_interp == "av2-hierarchy":  # every recall point, no precision floor
        first, min_precision = 0, 0.0
    else:
        first, min_precision = round(100 * cfg.min_recall) + 1, float(cfg.min_precision)
    ap = _in_threads(
        lambda part, part_npos: segment_aps(
            code, score, lo, hi, seg_class, part, part_npos, x_grid, first, min_precision
        ),
        counts,
        npos_w,
    )
    ap = ap.reshape(len(counts), n_lev, n_cls, n_th)
    class_ap = ap.mean(axis=3)
    groups, groups_ap0 = _group_figures(class_ap, npos_w, cfg)
    mean_ap = class_ap[:, 0, :].mean(axis=1)
    if matched.tp_col >= 0:
        tp_err = _tp_errors(inputs, cfg, matched, counts, npos_w, scene_of_pred, x_grid)
        with warnings.catch_warnings():  # a metric NaN for every class stays NaN, as in the plain NDS
            warnings.simplefilter("ignore", RuntimeWarning)
            err = np.nanmean(tp_err, axis=1)  # (R, M)
        scores = np.where(np.isfinite(err), np.maximum(0.0, 1.0 - err), 0.0)
        nd_score = (cfg.mean_ap_weight * mean_ap + scores.sum(axis=1)) / (cfg.mean_ap_weight + len(TP_METRICS))
    else:
        nd_score = np.full(len(counts), np.nan)
    return Replicates(
        draws=draws,
        levels=tuple(matched.levels),
        classes=tuple(cfg.class_names),
        class_ap=class_ap,
        groups=groups,
        groups_ap0=groups_ap0,
        mean_ap=mean_ap,
        nd_score=nd_score,
        num_gt=npos_w.astype(np.int64),
    )


def interval(values: np.ndarray, level: float) -> dict[str, float]:
    """{"lo", "hi"}: the percentile interval of the finite replicate values (NaN if none)."""
    finite = values[np.isfinite(values)]
    if len(finite) == 0:
        return {"lo": float("nan"), "hi": float("nan")}
    lo, hi = np.percentile(finite, [50 * (1 - level), 50 * (1 + level)])
    return {"lo": float(lo), "hi": float(hi)}


def interval_block(
    rep: Replicates, cfg: EvalConfig, level: float, num_objects: dict[str, int | None]
) -> dict[str, Any]:
    """The ``bootstrap`` block of metrics_summary.json."""

    def per_level(li: int) -> dict[str, Any]:
        return {
            "groups": {g: interval(v[:, li], level) for g, v in rep.groups.items()},
            "groups_ap0": {g: interval(v[:, li], level) for g, v in rep.groups_ap0.items()},
            "classes": {c: interval(rep.class_ap[:, li, i], level) for i, c in enumerate(rep.classes)},
        }

    block = {
        "replicates": rep.draws.replicates,
        "unit": UNIT,
        "level": float(level),
        "seed": rep.draws.seed,
        "method": "percentile",
        "num_scenes": len(rep.draws.scenes),
        "mean_ap": interval(rep.mean_ap, level),
        "nd_score": interval(rep.nd_score, level),
        **per_level(0),
    }
    block["lca"] = {str(lv): per_level(li) for li, lv in enumerate(rep.levels) if lv != 0}
    block["notes"] = interval_notes(len(rep.draws.scenes), cfg, num_objects)
    return block


def interval_notes(num_scenes: int, cfg: EvalConfig, num_objects: dict[str, int | None]) -> dict[str, str]:
    """Why an interval should not be read as the precision of a figure: "all" when the split has
    fewer than 2 scenes, and per group when its classes hold fewer than ``MIN_GROUP_OBJECTS``
    distinct objects (or the GT has no ``instance`` column to count them).
    """
    notes = {}
    if num_scenes < 2:
        notes["all"] = f"{num_scenes} scene(s): a scene bootstrap has nothing to resample, no interval is meaningful"
    for group, members in [*cfg.taxonomy.groups.items(), ("All", cfg.class_names)]:
        counted = [num_objects.get(c) for c in members]
        counts = [n for n in counted if n is not None]
        if len(counts) < len(counted):
            notes[group] = "objects not counted (the GT has no 'instance' column)"
            continue
        total, with_gt = sum(counts), sum(n > 0 for n in counts)
        if total < MIN_GROUP_OBJECTS:
            notes[group] = (
                f"rests on {total} object(s) in {with_gt} class(es) (< {MIN_GROUP_OBJECTS}): the interval "
                "says which scenes hold them more than how well the classes are detected"
            )
    return notes

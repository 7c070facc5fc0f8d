"""The scene bootstrap against its brute force: every replicate's tables built (a scene drawn k
times copied k times, its samples renamed) and scored by the plain evaluator.
"""

from dataclasses import replace

import numpy as np
import pyarrow as pa
import pytest

from lt3d.errors import LT3DError
from lt3d.eval import evaluate
from lt3d.eval.bootstrap import MIN_GROUP_OBJECTS, SceneDraws, interval
from lt3d.sim.cases import make_case
from lt3d.tables.table import Table


def with_scenes(case, samples_per_scene: int):
    """The case's frames with a scene every ``samples_per_scene`` samples."""
    n = len(case.frames)
    scenes = [f"scene-{i // samples_per_scene:03d}" for i in range(n)]
    frames = case.frames.with_column("scene", np.asarray(scenes, dtype=object))
    return replace(case, frames=frames)


def _renamed(table: Table, drawn: list[tuple[str, int]], scene_of: dict[str, str]) -> Table:
    """The rows of each drawn (scene, copy), sample tokens suffixed with the copy number."""
    tokens = np.asarray(table.col("sample_token")).astype(str)
    parts, names = [], []
    for scene, copy in drawn:
        rows = np.flatnonzero(np.array([scene_of[t] == scene for t in tokens], dtype=bool))
        parts.append(rows)
        names.append(np.char.add(tokens[rows], f"~{copy}"))
    rows = np.concatenate(parts) if parts else np.zeros(0, np.int64)
    data = table.data.take(pa.array(rows))
    data = data.set_column(
        data.column_names.index("sample_token"),
        "sample_token",
        pa.array(np.concatenate(names).tolist() if names else [], pa.string()),
    )
    samples = None
    if table.samples is not None:
        samples = tuple(f"{t}~{copy}" for scene, copy in drawn for t in table.samples if scene_of[t] == scene)
    return replace(table, data=data, samples=samples)


def brute_force_replicate(case, counts_row: np.ndarray, scenes: tuple[str, ...], protocol: str):
    """Plain evaluation of one replicate's tables."""
    tokens = np.asarray(case.frames.col("sample_token")).astype(str)
    scene_of = dict(zip(tokens, np.asarray(case.frames.col("scene")).astype(str)))
    drawn = [(scenes[s], copy) for s in range(len(scenes)) for copy in range(int(counts_row[s]))]
    tables = {k: _renamed(getattr(case, k), drawn, scene_of) for k in ("gt", "pred", "frames")}
    racks = _renamed(case.bike_racks, drawn, scene_of) if case.bike_racks is not None else None
    return evaluate(tables["gt"], tables["pred"], protocol, frames=tables["frames"], bike_racks=racks)


@pytest.mark.parametrize("protocol", ["nuscenes-lt3d", "nuscenes", "av2-lt3d"])
def test_each_replicate_equals_the_plain_evaluator_on_its_tables(protocol):
    """Same draws both ways: every replicate's mAP, NDS, group and class AP at every LCA level
    equal the plain evaluator's on the replicate built as tables (so the intervals are equal too:
    the fast path adds no Monte-Carlo error of its own).
    """
    case = with_scenes(
        make_case(
            n_samples=48,
            gt_per_sample=12,
            preds_per_sample=60,
            seed=3,
            tie_fraction=0.0,
            taxonomy="av2" if protocol == "av2-lt3d" else ("nuscenes" if protocol == "nuscenes" else "nuscenes-lt3d"),
        ),
        4,
    )
    replicates = 12
    report = evaluate(
        case.gt, case.pred, protocol, frames=case.frames, bike_racks=case.bike_racks, bootstrap=replicates, seed=7
    )
    rep = report.replicates
    assert rep.draws.counts.shape == (replicates, 12) and (rep.draws.counts.sum(axis=1) == 12).all()
    assert (rep.draws.counts == 0).any() and (rep.draws.counts >= 2).any()  # scenes left out and repeated
    assert len(np.unique(rep.mean_ap)) > replicates // 2 and not np.allclose(rep.mean_ap, report.mean_ap)
    for r in range(replicates):
        plain = brute_force_replicate(case, rep.draws.counts[r], rep.draws.scenes, protocol)
        assert rep.mean_ap[r] == pytest.approx(plain.mean_ap, abs=1e-12)
        if protocol != "av2-lt3d":
            assert rep.nd_score[r] == pytest.approx(plain.nd_score, abs=1e-12)
        lt3d = plain.summary["lt3d"]
        for li, level in enumerate(rep.levels):
            for c, name in enumerate(rep.classes):
                expected = np.mean(list(lt3d["lca_aps"][str(level)][name].values()))
                assert rep.class_ap[r, li, c] == pytest.approx(expected, abs=1e-12), (r, level, name)
            for group, values in rep.groups.items():
                np.testing.assert_allclose(values[r, li], lt3d["groups"][group][str(level)], atol=1e-12, equal_nan=True)
                np.testing.assert_allclose(
                    rep.groups_ap0[group][r, li], lt3d["groups_ap0"][group][str(level)], atol=1e-12, equal_nan=True
                )
        assert rep.num_gt[r].tolist() == [lt3d["num_gt"][c] for c in rep.classes]


def test_drawing_every_scene_once_is_the_plain_evaluation():
    """A replicate that draws each scene once is the split itself: it reproduces the point
    estimate exactly (TP errors and the LCA levels included).
    """
    case = with_scenes(make_case(n_samples=40, gt_per_sample=15, preds_per_sample=80, seed=5), 5)
    report = evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, bike_racks=case.bike_racks, bootstrap=1)
    draws = report.replicates.draws
    identity = SceneDraws(draws.scenes, np.ones((1, len(draws.scenes)), np.int64), 0)
    from lt3d.eval.bootstrap import sample_scenes, scene_bootstrap, scene_of_samples
    from lt3d.eval.inputs import prepare_inputs
    from lt3d.eval.metrics import match_predictions

    cfg = report.config
    inputs = prepare_inputs(case.gt, case.pred, cfg, case.frames, case.bike_racks)
    rep = scene_bootstrap(
        inputs,
        cfg,
        match_predictions(inputs, cfg),
        identity,
        sample_scenes(inputs, scene_of_samples(case.frames, inputs.sample_tokens), identity),
    )
    assert rep.mean_ap[0] == pytest.approx(report.mean_ap, abs=1e-12)
    assert rep.nd_score[0] == pytest.approx(report.nd_score, abs=1e-12)
    for group, value in report.summary["lt3d"]["groups"].items():
        for li, level in enumerate(rep.levels):
            np.testing.assert_allclose(rep.groups[group][0, li], value[str(level)], atol=1e-12, equal_nan=True)


def test_intervals_from_independent_seeds_agree_within_the_monte_carlo_error():
    """Two seeds, 400 replicates each: the 2.5 % and 97.5 % points agree within the order
    statistic bound. With n replicates, the empirical q-quantile lies between the order
    statistics n*q -/+ 3*sqrt(n*q*(1-q)) of the bootstrap distribution with probability > 0.997;
    the tolerance is the spread of the pooled replicates between those ranks, for each seed.
    """
    case = with_scenes(make_case(n_samples=60, gt_per_sample=12, preds_per_sample=60, seed=11), 5)
    a = evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, bootstrap=400, seed=1)
    b = evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, bootstrap=400, seed=2)
    pooled = np.sort(np.concatenate([a.replicates.mean_ap, b.replicates.mean_ap]))
    n = 400
    for q, key in ((0.025, "lo"), (0.975, "hi")):
        half = 3 * np.sqrt(n * q * (1 - q)) / n
        lo_rank, hi_rank = (max(0.0, q - half), min(1.0, q + half))
        tolerance = np.quantile(pooled, hi_rank) - np.quantile(pooled, lo_rank)
        assert abs(a.summary["bootstrap"]["mean_ap"][key] - b.summary["bootstrap"]["mean_ap"][key]) <= 2 * tolerance
    assert a.replicates.draws.counts.tolist() != b.replicates.draws.counts.tolist()


def test_bootstrap_block_keys_and_report_ci():
    case = with_scenes(make_case(n_samples=40, seed=2), 4)
    report = evaluate(
        case.gt,
        case.pred,
        "nuscenes-lt3d",
        frames=case.frames,
        bike_racks=case.bike_racks,
        bootstrap=50,
        seed=3,
        ci=0.9,
    )
    block = report.summary["bootstrap"]
    assert {k: block[k] for k in ("replicates", "unit", "level", "seed", "num_scenes")} == {
        "replicates": 50,
        "unit": "scene",
        "level": 0.9,
        "seed": 3,
        "num_scenes": 10,
    }
    assert set(block["groups"]) == {"Many", "Medium", "Few", "All"}
    assert set(block["classes"]) == set(report.config.class_names)
    assert set(block["lca"]) == {"1", "2"}
    rep = report.replicates
    # the interval is the 5th and 95th percentile of the replicates (hand: numpy on the arrays)
    lo, hi = np.percentile(rep.groups["Few"][:, 0][np.isfinite(rep.groups["Few"][:, 0])], [5, 95])
    assert report.ci("Few") == (pytest.approx(lo), pytest.approx(hi))
    assert report.ci("mean_ap") == (
        pytest.approx(np.percentile(rep.mean_ap, 5)),
        pytest.approx(np.percentile(rep.mean_ap, 95)),
    )
    assert report.ci("car", level=2) == (
        block["lca"]["2"]["classes"]["car"]["lo"],
        block["lca"]["2"]["classes"]["car"]["hi"],
    )
    # the GT of make_case has no instance column: objects are not counted, and the notes say so
    assert "instance" in block["notes"]["Few"]
    with pytest.raises(LT3DError, match="no group or class"):
        report.ci("nothing")


def test_notes_for_one_scene_and_few_objects():
    case = make_case(n_samples=12, seed=4)  # 12 samples: one scene of make_case's 40-sample scenes
    gt = case.gt.with_column("instance", np.asarray([f"obj{i % 3}" for i in range(len(case.gt))], dtype=object))
    report = evaluate(gt, case.pred, "nuscenes-lt3d", frames=case.frames, bike_racks=case.bike_racks, bootstrap=20)
    notes = report.summary["bootstrap"]["notes"]
    assert "1 scene" in notes["all"]
    objects = report.summary["lt3d"]["num_objects"]
    assert all(n <= 3 for n in objects.values())
    assert sum(objects[c] for c in report.config.taxonomy.groups["Few"]) < MIN_GROUP_OBJECTS
    assert "object" in notes["Few"]
    # one scene: every replicate is the split itself, so the interval collapses to the point
    assert report.ci("All") == (pytest.approx(report.groups["All"]), pytest.approx(report.groups["All"]))


def test_object_counts_are_distinct_instances_of_evaluated_boxes():
    case = make_case(n_samples=20, seed=6)
    tokens = np.asarray(case.gt.col("sample_token")).astype(str)
    labels = np.asarray(case.gt.col("label")).astype(str)
    # an object per (label, sample parity): many boxes, few objects
    instance = np.char.add(labels, np.array([str(int(t[-1]) % 2) for t in tokens]))
    gt = case.gt.with_column("instance", instance.astype(object))
    report = evaluate(gt, case.pred, "nuscenes-lt3d", frames=case.frames, bike_racks=case.bike_racks)
    lt3d = report.summary["lt3d"]
    for name, n in lt3d["num_objects"].items():
        assert n == (0 if lt3d["num_gt"][name] == 0 else n) and n <= 2
        assert (n > 0) == (lt3d["num_gt"][name] > 0)
    assert lt3d["group_definition"]["Few"] == list(report.config.taxonomy.groups["Few"])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"bootstrap": -1}, "bootstrap"),
        ({"bootstrap": 2.5}, "bootstrap"),
        ({"bootstrap": 10, "ci": 1.0}, "ci"),
        ({"bootstrap": 10, "seed": -3}, "seed"),
        ({"bootstrap": 10, "seed": 2**64}, "seed"),
    ],
)
def test_bad_bootstrap_options_are_refused_before_any_work(kwargs, match):
    case = make_case(n_samples=4, seed=0)
    with pytest.raises(LT3DError, match=match):
        evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, **kwargs)


def test_bootstrap_needs_scenes():
    case = make_case(n_samples=4, seed=0)
    frames = replace(case.frames, data=case.frames.data.drop_columns(["scene"]))
    with pytest.raises(LT3DError, match="scene"):
        evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=frames, bootstrap=5)


def test_interval_is_the_percentile_of_finite_values():
    values = np.array([np.nan, 1.0, 2.0, 3.0, 4.0, np.nan])
    assert interval(values, 0.5) == {"lo": 1.75, "hi": 3.25}  # numpy's linear rule on [1, 2, 3, 4]
    assert np.isnan(interval(np.array([np.nan]), 0.95)["lo"])

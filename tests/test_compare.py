"""Paired comparison (``lt3d.compare``, ``lt3d-fuse compare``) and ``eval --bootstrap`` from the CLI."""

import json

import numpy as np
import pytest
from test_bootstrap import with_scenes

import lt3d
from lt3d.errors import LT3DError
from lt3d.sim.cases import make_case
from lt3d.tables.gt_dir import GTDir, write_gt_dir
from lt3d.tables.io import write_parquet


@pytest.fixture(scope="module")
def case():
    return with_scenes(make_case(n_samples=40, gt_per_sample=15, preds_per_sample=80, seed=8), 4)


def _worse(case, seed=0):
    """The case's predictions with half their scores shuffled: a weaker detector on the same boxes."""
    rng = np.random.default_rng(seed)
    score = np.asarray(case.pred.col("score"), dtype=float).copy()
    pick = rng.random(len(score)) < 0.5
    score[pick] = rng.permutation(score[pick])
    return case.pred.with_column("score", score)


def test_a_table_against_itself_is_exactly_zero(case):
    result = lt3d.compare(case.gt, case.pred, case.pred, frames=case.frames, bike_racks=case.bike_racks, bootstrap=60)
    checked = 0
    for group, value in result.reports[0].groups.items():
        if np.isnan(value):  # a group without GT in the split has no figure to compare
            assert np.isnan(result.delta("B", group)["delta"])
            continue
        assert result.delta("B", group) == {"delta": 0.0, "lo": 0.0, "hi": 0.0, "p_better": 0.0}
        checked += 1
    assert checked >= 3
    assert result.delta("B", "mean_ap")["lo"] == result.delta("B", "mean_ap")["hi"] == 0.0
    assert result.delta("B", "car", level=2)["delta"] == 0.0


def test_paired_deltas_are_replicate_differences_under_the_same_draws(case):
    worse = _worse(case)
    result = lt3d.compare(
        case.gt,
        case.pred,
        worse,
        names=["full", "shuffled"],
        frames=case.frames,
        bike_racks=case.bike_racks,
        bootstrap=80,
        seed=4,
    )
    a, b = (
        lt3d.evaluate(case.gt, t, "nuscenes-lt3d", frames=case.frames, bike_racks=case.bike_racks, bootstrap=80, seed=4)
        for t in (case.pred, worse)
    )
    assert np.array_equal(a.replicates.draws.counts, b.replicates.draws.counts)
    diff = b.replicates.groups["All"][:, 0] - a.replicates.groups["All"][:, 0]
    d = result.delta("shuffled", "All")
    assert d["delta"] == pytest.approx(b.groups["All"] - a.groups["All"])
    assert (d["lo"], d["hi"]) == (pytest.approx(np.percentile(diff, 2.5)), pytest.approx(np.percentile(diff, 97.5)))
    assert d["p_better"] == pytest.approx(np.mean(diff > 0))
    assert d["delta"] < 0 and d["hi"] < 0  # shuffling scores hurts in every draw here
    md = result.markdown()
    assert "| shuffled − full |" in md and "paired scene-bootstrap" in md


def test_the_mean_of_tables_against_a_brute_force_of_each_draw():
    """``mean=True``: each figure's value is the mean of the tables' plain figures, and its interval
    the percentile of the per-draw means, each draw's tables built and scored by the plain
    evaluator (``test_bootstrap.brute_force_replicate``) with the draws the comparison used. No
    tied scores: a scene drawn twice then has no tie whose order the two paths could break apart.
    """
    from dataclasses import replace

    from test_bootstrap import brute_force_replicate

    case = with_scenes(make_case(n_samples=40, gt_per_sample=15, preds_per_sample=80, seed=8, tie_fraction=0.0), 4)

    tables = [case.pred, _worse(case, seed=1), _worse(case, seed=2)]
    result = lt3d.compare(
        case.gt, *tables, names=["s0", "s1", "s2"], frames=case.frames, bike_racks=case.bike_racks, bootstrap=9, seed=5
    )
    assert "mean" not in result.summary  # only when asked
    result = lt3d.compare(
        case.gt,
        *tables,
        names=["s0", "s1", "s2"],
        frames=case.frames,
        bike_racks=case.bike_racks,
        bootstrap=9,
        seed=5,
        mean=True,
    )
    mean = result.summary["mean"]
    draws = result.reports[0].replicates.draws
    per_draw = [
        [brute_force_replicate(replace(case, pred=t), draws.counts[r], draws.scenes, "nuscenes-lt3d") for t in tables]
        for r in range(draws.replicates)
    ]
    plain = [lt3d.evaluate(case.gt, t, "nuscenes-lt3d", frames=case.frames, bike_racks=case.bike_racks) for t in tables]
    checked = 0
    for level in ("0", "1", "2"):
        block = mean if level == "0" else mean["lca"][level]
        for group in ("Many", "Medium", "Few", "All"):
            values = np.array([[p.summary["lt3d"]["groups"][group][level] for p in draw] for draw in per_draw])
            got = block["groups"][group]
            point = np.mean([p.summary["lt3d"]["groups"][group][level] for p in plain])
            if np.isnan(point):
                assert np.isnan(got["value"])
                continue
            means = values.mean(axis=1)
            assert got["value"] == pytest.approx(point, abs=1e-12)
            assert got["lo"] == pytest.approx(np.percentile(means, 2.5), abs=1e-12)
            assert got["hi"] == pytest.approx(np.percentile(means, 97.5), abs=1e-12)
            checked += 1
    assert checked >= 9
    assert mean["tables"] == 3 and mean["mean_ap"]["value"] == pytest.approx(np.mean([p.mean_ap for p in plain]))
    assert mean["classes"]["car"]["lo"] <= mean["classes"]["car"]["value"] <= mean["classes"]["car"]["hi"]
    assert "| mean of the 3 tables |" in result.markdown()


def test_compare_refuses_bad_calls(case):
    with pytest.raises(LT3DError, match="at least two"):
        lt3d.compare(case.gt, case.pred, frames=case.frames)
    with pytest.raises(LT3DError, match="names"):
        lt3d.compare(case.gt, case.pred, case.pred, names=["x"], frames=case.frames)
    with pytest.raises(LT3DError, match="own name"):
        lt3d.compare(case.gt, case.pred, case.pred, names=["x", "x"], frames=case.frames)
    with pytest.raises(LT3DError, match="bootstrap"):
        lt3d.compare(case.gt, case.pred, case.pred, frames=case.frames, bootstrap=0)


def _both(files):
    """``compare`` of the two tables in ``files`` on its GT_DIR."""
    return ("compare", "--gt", files / "gt", "--pred", files / "full.parquet", "--pred", files / "shuffled.parquet")


@pytest.fixture(scope="module")
def files(case, tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    write_gt_dir(root / "gt", GTDir(case.gt, case.frames, None, case.bike_racks))
    write_parquet(case.pred, root / "full.parquet")
    write_parquet(_worse(case), root / "shuffled.parquet")
    return root


def test_compare_cli_writes_json_table_and_figure(files, tmp_path, run_cli):
    out = tmp_path / "cmp"
    code, stdout, err = run_cli(
        *_both(files),
        "--bootstrap",
        "50",
        "-o",
        out,
    )
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["compare.json", "compare.md", "compare_deltas.png"]
    summary = json.loads((out / "compare.json").read_text())
    assert summary["baseline"] == "full" and summary["methods"] == ["full", "shuffled"]
    assert summary["bootstrap"]["replicates"] == 50 and summary["bootstrap"]["unit"] == "scene"
    assert set(summary["deltas"]["shuffled"]["groups"]) == {"Many", "Medium", "Few", "All"}
    assert "| shuffled − full |" in stdout and "mean" not in summary
    code, stdout, err = run_cli(
        *_both(files),
        "--bootstrap",
        "50",
        "--mean",
        "-o",
        tmp_path / "mean",
    )
    assert code == 0, err
    mean = json.loads((tmp_path / "mean" / "compare.json").read_text())["mean"]
    figures = summary["figures"]
    want = (figures["full"]["groups"]["All"]["0"] + figures["shuffled"]["groups"]["All"]["0"]) / 2
    assert mean["tables"] == 2 and mean["groups"]["All"]["value"] == pytest.approx(want)
    assert "| mean of the 2 tables |" in stdout
    # the same folder again: refused, nothing changed; with --overwrite only the report's files are replaced
    (out / "mine.txt").write_text("keep me")
    before = (out / "compare.json").read_bytes()
    code, _, err = run_cli(
        *_both(files),
        "--bootstrap",
        "20",
        "-o",
        out,
    )
    assert code == 1 and "not empty" in err and "--overwrite" in err
    assert (out / "compare.json").read_bytes() == before
    code, _, err = run_cli(
        *_both(files),
        "--bootstrap",
        "20",
        "-o",
        out,
        "--overwrite",
        "-q",
    )
    assert code == 0, err
    assert (out / "mine.txt").read_text() == "keep me"
    assert json.loads((out / "compare.json").read_text())["bootstrap"]["replicates"] == 20


@pytest.mark.parametrize(
    "args, message",
    [
        (["--bootstrap", "0"], "--bootstrap"),
        (["--ci", "1.5"], "ci"),
        (["--names", "a"], "--names"),
        (["--seed", "-1"], "seed"),
    ],
)
def test_compare_cli_refuses_before_any_work(files, tmp_path, run_cli, args, message):
    out = tmp_path / "cmp"
    code, _, err = run_cli(
        *_both(files),
        "-o",
        out,
        *args,
    )
    assert code == 1 and message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_eval_cli_bootstrap(files, tmp_path, run_cli):
    out = tmp_path / "report"
    code, stdout, err = run_cli(
        "eval",
        "--gt",
        files / "gt",
        "--pred",
        files / "full.parquet",
        "-o",
        out,
        "--bootstrap",
        "40",
        "--seed",
        "3",
        "--ci",
        "0.9",
        "--no-plots",
    )
    assert code == 0, err
    summary = json.loads((out / "metrics_summary.json").read_text())
    block = summary["bootstrap"]
    assert (block["replicates"], block["seed"], block["level"], block["num_scenes"]) == (40, 3, 0.9, 10)
    lo, hi = block["groups"]["All"]["lo"], block["groups"]["All"]["hi"]
    assert lo <= summary["lt3d"]["groups"]["All"]["0"] <= hi
    assert f"[{lo:.4f}, {hi:.4f}]" in stdout
    code, _, err = run_cli(
        "eval", "--gt", files / "gt", "--pred", files / "full.parquet", "-o", tmp_path / "r2", "--bootstrap", "-5"
    )
    assert code == 1 and "bootstrap" in err and not (tmp_path / "r2").exists()


def test_compare_saved_report_folders_as_a_papers_table(files, tmp_path, run_cli):
    reports = []
    for name in ("full", "shuffled"):
        out = tmp_path / name
        code, _, err = run_cli(
            "eval",
            "--gt",
            files / "gt",
            "--pred",
            files / f"{name}.parquet",
            "-o",
            out,
            "--no-plots",
            "-q",
            *(["--bootstrap", "20"] if name == "full" else []),
        )
        assert code == 0, err
        reports.append(out)
    summaries = [json.loads((r / "metrics_summary.json").read_text()) for r in reports]
    for fmt, suffix in (("md", "md"), ("latex", "tex"), ("csv", "csv")):
        out = tmp_path / f"cmp_{fmt}"
        code, stdout, err = run_cli(
            "compare", "--report", reports[0], "--report", reports[1], "--names", "CP,shuf", "--format", fmt, "-o", out
        )
        assert code == 0, err
        text = (out / f"table.{suffix}").read_text()
        assert (out / "per_class.png").is_file()
        # the oracle: the reports' own summaries, in %
        all_full = f"{100 * summaries[0]['lt3d']['groups']['All']['0']:.1f}"
        all_shuf = f"{100 * summaries[1]['lt3d']['groups']['All']['0']:.1f}"
        assert all_full in text and all_shuf in text and "CP" in text and "shuf" in text
        lo = 100 * summaries[0]["bootstrap"]["groups"]["All"]["lo"]
        assert f"{lo:.1f}" in text  # the saved interval of the report that has one
    rows = (tmp_path / "cmp_csv" / "table.csv").read_text().splitlines()
    assert rows[0] == "method,Many,Medium,Few,All,NDS" and len(rows) == 3
    assert "\\begin{tabular}" in (tmp_path / "cmp_latex" / "table.tex").read_text()
    code, _, err = run_cli("compare", "--report", reports[0], "--gt", files / "gt", "-o", tmp_path / "x")
    assert code == 1 and "not both" in err
    code, _, err = run_cli("compare", "--report", reports[0], "--report", reports[1], "--mean", "-o", tmp_path / "x")
    assert code == 1 and "--mean needs the tables" in err and not (tmp_path / "x").exists()

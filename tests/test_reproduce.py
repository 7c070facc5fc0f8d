"""`lt3d-fuse reproduce` end to end at a toy size (one epoch of four samples per detector): every
row, the table files, the plots and the commands; a second run skips every step.
"""

import json

import pytest
from helpers import TOY_STUDY


@pytest.mark.slow
def test_reproduce_runs_every_row_and_resumes(toy_study, run_cli):
    out, stdout = toy_study
    args = ("reproduce", "-o", out, *TOY_STUDY)
    rows = (out / "table.csv").read_text().splitlines()
    assert rows[0] == "method,Many_lca0,Many_lca1,Medium_lca0,Medium_lca1,Few_lca0,Few_lca1,All_lca0,All_lca1"
    names = [r.split(",")[0] for r in rows[1:]]
    assert names[:3] == ["FCOS3D", "PointPillars", "PointPillars + hierarchy"] and len(names) == 12
    assert any(n.startswith("CenterPoint + hierarchy + filter (") for n in names)
    assert names[-3:] == [
        "CenterPoint + hierarchy + late fusion (calibrated on val)",
        "CenterPoint + hierarchy + IJCV late fusion (calibrated on val)",
        "CenterPoint + hierarchy ⊕ PointPillars + hierarchy (WBF)",
    ]
    values = [float(v) for r in rows[1:] for v in r.split(",")[1:]]
    # A group none of whose classes has test GT (likely on a 3-scene world) is n/a (NaN), the rest APs.
    assert all(v != v or 0.0 <= v <= 100.0 for v in values)
    assert all(0.0 <= float(v) <= 100.0 for r in rows[1:] for v in r.split(",")[-2:])  # All: some class has GT
    if any(v != v for v in values):
        assert "n/a" in (out / "table.md").read_text()
    for png in ("confusion_centerpoint_vs_fcos3d.png", "ap_vs_distance.png"):
        assert (out / png).stat().st_size > 5000
    commands = (out / "commands.sh").read_text()
    first_table = (out / "table.md").read_text()
    assert commands.count("lt3d-fuse train ") == 6 and commands.count("lt3d-fuse calibrate ") == 2
    # The IJCV rule is calibrated on val (its c and LiDAR thresholds) and fuses test with that file.
    ijcv = [line for line in commands.splitlines() if "--preset lt3d-lf-ijcv" in line]
    assert len(ijcv) == 1 and "centerpoint_hier_val.parquet" in ijcv[0] and "gt_val" in ijcv[0]
    assert json.loads((out / "latefusion_ijcv_calib.json").read_text())["rule"] == "lt3d-lf-ijcv"
    ensembles = [line for line in commands.splitlines() if line.startswith("lt3d-fuse ensemble ")]
    assert (
        len(ensembles) == 1
        and "centerpoint_hier_test.parquet" in ensembles[0]
        and "pointpillars_hier_test.parquet" in ensembles[0]
    )
    assert "test GT boxes per class" in stdout
    # The filter radius was chosen on val: the sweep ran on the val detections only, and every
    # evaluation on test (held out from training and from every choice).
    sweep = json.loads((out / "sweep" / "centerpoint_hier" / "sweep.json").read_text())
    assert sweep["best_radius_overall"] is None or sweep["best_radius_overall"] > 0
    assert "centerpoint_hier_val.parquet" in commands.split("lt3d-fuse sweep")[2].split("\n")[0]
    evals = [line for line in commands.splitlines() if line.startswith("lt3d-fuse eval ")]
    assert len(evals) == 12 and all("gt_test" in line for line in evals)
    # Re-running resumes: every step is already done.
    code, _, err = run_cli(*args)
    assert code == 0, err
    again = (out / "commands.sh").read_text()
    assert "lt3d-fuse train " not in again.replace("# done already: lt3d-fuse train ", "")
    # ... and its table says the time it took is this run's, not the study's (a fresh run: in all).
    table = (out / "table.md").read_text()
    assert " min in all; " in first_table and " min in all" not in table
    done = again.count("# done already: ")
    assert done > 40 and f"min in this run, which resumed a study with {done} step(s) done; " in table


@pytest.mark.slow
def test_reproduce_over_seeds_reports_mean_and_sd_of_the_seeds_tables(tmp_path, run_cli):
    import numpy as np

    out = tmp_path / "study"
    code, stdout, err = run_cli(
        "reproduce",
        "-o",
        out,
        "--scenes",
        3,
        "--samples-per-scene",
        3,
        "--epochs",
        1,
        "--samples-per-epoch",
        4,
        "--batch-size",
        2,
        "--workers",
        0,
        "--seeds",
        "0,1",
    )
    assert code == 0, err
    # One world and one GT per split, shared; each seed trains its own six runs.
    assert (out / "world" / "splits.json").is_file() and not (out / "seed0" / "world").exists()
    commands = (out / "commands.sh").read_text()
    trains = [line for line in commands.splitlines() if line.startswith("lt3d-fuse train ")]
    assert len(trains) == 12
    assert sum("--seed 0 " in t for t in trains) == 6 and sum("--seed 1 " in t for t in trains) == 6
    assert all("/seed0/" in t for t in trains if "--seed 0 " in t)

    def read(path):
        lines = (path / "table.csv").read_text().splitlines()
        header = lines[0].split(",")
        return header, {r.split(",")[0]: [float(v) for v in r.split(",")[1:]] for r in lines[1:]}

    def by_method(table):
        return {name.split(" (")[0]: values for name, values in table.items()}

    keys = [f"{g}@{lvl}" for g in ("Many", "Medium", "Few", "All") for lvl in ("0", "1")]
    _, seed0 = read(out / "seed0")
    _, seed1 = read(out / "seed1")
    header, summary = read(out)
    assert header[1:3] == ["Many_lca0_mean", "Many_lca0_sd"] and len(header) == 17
    assert len(summary) == 12
    # The oracle: numpy's mean and sample sd (ddof=1) of the two seeds' own tables, row by row.
    # A seed's filter row is named with the radius it chose, so rows are matched by position.
    for (name, got), a, b in zip(summary.items(), seed0.values(), seed1.values()):
        pair = np.array([a, b])
        want = np.stack([pair.mean(0), pair.std(0, ddof=1)], axis=1).ravel()
        finite = np.isfinite(want)
        assert np.allclose(np.array(got)[finite], want[finite], atol=1e-3), name
        assert np.isnan(np.array(got)[~finite]).all(), name
    assert (out / "table.png").stat().st_size > 5000
    assert "mean ± sd over training seeds 0, 1" in (out / "table.md").read_text()
    # Each row's seed mean with its scene-bootstrap interval (intervals.csv, fractions): the value
    # is the mean of the seeds' own tables (the oracle above: table.csv), and table.md shows the
    # LCA 0 interval beside it.
    rows = [r.split(",") for r in (out / "intervals.csv").read_text().splitlines()]
    assert rows[0] == ["method", "key", "value", "lo", "hi"] and len(rows) == 1 + 12 * 8
    ci = {(r[0], r[1]): [float(v) for v in r[2:]] for r in rows[1:]}
    md = (out / "table.md").read_text()
    assert "Many (LCA 0 [95 % CI] / 1)" in md and "interval of the seed mean" in md
    columns = {key: 2 * i for i, key in enumerate(keys)}  # each key's mean column in table.csv
    for method, got in summary.items():  # the top-level table.csv names its rows by method
        line = next(r for r in md.splitlines() if r.startswith((f"| {method} |", f"| {method} (")))
        for key, col in columns.items():
            value, lo, hi = ci[method, key]
            if np.isnan(got[col]):
                assert np.isnan(value), (method, key)
                continue
            assert abs(100 * value - got[col]) < 1e-3 and lo <= hi, (method, key)
            if key.endswith("@0"):
                assert f"[{100 * lo:.1f}, {100 * hi:.1f}]" in line, (method, key, line)
    compare = (out / "commands.sh").read_text().split("--mean")
    assert len(compare) == 13  # one `compare --mean` of the two seeds' tables a row

    # gaps.csv: each changed row minus the row it changes, seed by seed (oracle: the seeds' own
    # tables, subtracted here; rows named by their method, the chosen radius stripped).
    per_seed = [by_method(seed0), by_method(seed1)]
    lines = (out / "gaps.csv").read_text().splitlines()
    assert lines[0].split(",")[:8] == [
        "method",
        "base",
        "Many_lca0_mean",
        "Many_lca0_sd",
        "Many_lca0_up",
        "Many_lca0_down",
        "Many_lca0_called",
        "Many_lca0_scenes_agree",
    ]
    scene_rows = [r.split(",") for r in (out / "gaps_scenes.csv").read_text().splitlines()[1:]]
    scene = {(r[0], int(r[2]), r[3]): [float(v) for v in r[4:]] for r in scene_rows}
    assert len(scene) == 9 * 2 * 8
    gaps = {r.split(",")[0]: r.split(",") for r in lines[1:]}
    assert gaps["CenterPoint + hierarchy + late fusion"][1] == "CenterPoint + hierarchy" and len(gaps) == 9
    assert gaps["CenterPoint + hierarchy + IJCV late fusion"][1] == "CenterPoint + hierarchy + late fusion"
    for method, row in gaps.items():
        for col in range(8):  # Many, Medium, Few, All at LCA 0 and 1, as the seed tables order them
            diffs = np.array([t[method][col] - t[row[1]][col] for t in per_seed])
            mean, sd, up, down, called, agree = row[2 + 6 * col : 8 + 6 * col]
            intervals = [scene[method, s, keys[col]] for s in (0, 1)]
            if np.isnan(diffs).any():
                assert mean == "nan" and called == "0" and agree == "0", method
                continue
            # each seed's scene-bootstrap point difference is that seed's table difference (AP points)
            for (delta, lo, hi, _), d in zip(intervals, diffs):
                assert abs(100 * delta - d) < 1e-2 and lo <= hi, method
            side = [(lo > 0) if diffs.mean() > 0 else (hi < 0) for _, lo, hi, _ in intervals]
            assert int(agree) == (sum(side) if diffs.mean() != 0 else 0), method
            assert abs(float(mean) - diffs.mean()) < 1e-3 and abs(float(sd) - diffs.std(ddof=1)) < 1e-3, method
            assert (int(up), int(down)) == ((diffs > 0).sum(), (diffs < 0).sum()), method
            agree = (diffs > 0).all() or (diffs < 0).all()
            assert called == str(int(bool(agree and abs(diffs.mean()) > diffs.std(ddof=1)))), method
    assert "Paired gaps in mAP points" in (out / "gaps.md").read_text()
    assert (out / "seed1" / "ap_vs_distance.png").is_file()
    # The seed ensemble: the two seeds' CenterPoint + hierarchy tables fused once; its row's gain
    # is the ensemble's figure minus each seed's own table (oracle: the seeds' table.csv).
    ensemble = (out / "ensemble.md").read_text()
    assert "seeds 0, 1 ensembled (WBF)" in ensemble and "minus each seed's own table" in ensemble
    report = json.loads((out / "ensemble" / "eval" / "metrics_summary.json").read_text())
    all_ens = 100 * report["lt3d"]["groups"]["All"]["0"]
    col_all = 6  # All at LCA 0 in the seed tables' columns
    gains = np.array([all_ens - t["CenterPoint + hierarchy"][col_all] for t in per_seed])
    cell = ensemble.split("| minus each seed's own table |")[1].split("|")[3].strip()  # Many, Medium, Few, All
    assert cell.startswith(f"{gains.mean():+.1f} ± "), (cell, gains)
    assert report["bootstrap"]["replicates"] == 1000


@pytest.mark.parametrize("seeds", ["0,a", "1,1", "-1,2"])
def test_reproduce_refuses_bad_seed_lists_before_any_work(tmp_path, run_cli, seeds):
    code, _, err = run_cli("reproduce", "-o", tmp_path / "study", "--seeds", seeds)
    assert code != 0 and "--seeds" in err and err.count("\n") <= 1
    assert not (tmp_path / "study").exists()

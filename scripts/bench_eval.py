"""Benchmark the evaluator against nuscenes-devkit: whole commands, and their parts.

    python scripts/bench_eval.py            # whole processes on a 600-sample val split, kernels at val scale
    python scripts/bench_eval.py --full     # whole processes at val scale (150 val scenes, ~6000 samples;
                                            # the devkit takes minutes there)

Four sections, each labelled:

0. **Start-up**: ``lt3d-fuse --help`` and the evaluator's imports, next to the bare interpreter.

1. **Whole process** (the headline; also the default figures' cost as a ratio to ``--no-plots``):
   a tables-only synthetic nuScenes dataroot
   (``lt3d-fuse synth --tables-only``) and a results JSON of noisy detections of its val GT
   (10 classes, as mmdetection3d writes them). Timed as a user runs them, start-up and I/O
   included: ours ``lt3d-fuse eval --protocol nuscenes`` on a GT_DIR from ``lt3d-fuse gt`` (and
   the ``gt`` export too), the devkit's ``NuScenesEval(...).main()`` with its
   ``NuScenes(...)`` load, each in a fresh Python process. Both mAP and NDS are printed and
   compared.
2. **In-process kernels** at val scale (6019 generated samples, 500 predictions each): our full
   ``nuscenes-lt3d`` report and the ``nuscenes`` metric, median of ``--repeats`` runs.
3. **The devkit's parts** on the first ``--devkit-samples`` samples of that case, through the
   test bridge (``tests/support/devkit_bridge.py``): building its ``DetectionBox`` objects,
   ``filter_eval_boxes``, and ``DetectionEval.evaluate`` itself, timed separately, against our
   in-process evaluation of the same subset.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from installed_bytecode import compile_lt3d

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
LT3D_FUSE = str(Path(sys.executable).with_name("lt3d-fuse"))

DEVKIT_WHOLE = """
import sys
from nuscenes import NuScenes
from nuscenes.eval.common.config import config_factory
from nuscenes.eval.detection.evaluate import NuScenesEval
dataroot, results, out = sys.argv[1:4]
nusc = NuScenes(version="v1.0-trainval", dataroot=dataroot, verbose=False)
NuScenesEval(nusc, config_factory("detection_cvpr_2019"), results, eval_set="val", output_dir=out,
             verbose=False).main(plot_examples=0, render_curves=False)
"""


# The part of any evaluation of a results JSON that no reader avoids: its bytes decoded, with the
# reader's own typed structs (msgspec's fastest mode: no dicts, no GC tracking) but none of the
# reader's column building or checks, timed in a fresh process.
JSON_DECODE = """
import sys, time
import msgspec
from lt3d.convert.nuscenes_json import _Results
t0 = time.perf_counter()
with open(sys.argv[1], "rb") as f:
    msgspec.json.decode(f.read(), type=_Results)
print(time.perf_counter() - t0)
"""


# The eval command's steps, each timed, in one fresh process (what `lt3d-fuse eval --protocol
# nuscenes --no-plots -q` runs, in its order; the CLI's own start-up is the --help figure). Inside
# the CLI's pandas block, as the command runs: pyarrow would otherwise import pandas (~0.5 s) at
# the first table read.
EVAL_PARTS = """
import sys, tempfile, time
from lt3d.pandas_block import pandas_blocked
pandas_blocked("eval").__enter__()
t0 = time.perf_counter()
from lt3d.tables.gt_dir import read_gt_dir
from lt3d.eval import evaluate, load_config
from lt3d.convert.formats import read_boxes3d
t1 = time.perf_counter()
gt_dir = read_gt_dir(sys.argv[1])
cfg = load_config("nuscenes")
t2 = time.perf_counter()
pred = read_boxes3d(sys.argv[2], taxonomy=cfg.taxonomy.name, dictionary_strings=True)
t3 = time.perf_counter()
report = evaluate(gt_dir.gt, pred, cfg, frames=gt_dir.frames, bike_racks=gt_dir.bike_racks)
t4 = time.perf_counter()
with tempfile.TemporaryDirectory() as tmp:
    report.write(tmp)
t5 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
"""


def rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def median_time(fn, repeats: int):
    """(median seconds over ``repeats`` calls, last result): this shared machine is noisy."""
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def timed_process(cmd: list[str]) -> float:
    """Wall seconds of a whole child process (which must succeed)."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:3])} ... failed:\n{proc.stderr[-2000:]}")
    return elapsed


def noisy_detections(gt_path: Path, preds_per_sample: int, seed: int):
    """A Boxes3D table of detections of the GT: 85 % of the GT boxes found with centre noise
    (sigma 0.4 m), plus false positives near the ego up to ``preds_per_sample`` per sample.
    """
    from lt3d.tables.io import read_parquet
    from lt3d.tables.schema import TableKind
    from lt3d.tables.table import table_from_columns

    gt = read_parquet(gt_path, TableKind.BOXES3D)
    rng = np.random.default_rng(seed)
    found = rng.random(len(gt)) < 0.85
    cols = {
        c: gt.col(c)[found]
        for c in ("sample_token", "label", "x", "y", "z", "length", "width", "height", "yaw", "vx", "vy", "attribute")
    }
    n = int(found.sum())
    cols["x"] = cols["x"] + rng.normal(0, 0.4, n)
    cols["y"] = cols["y"] + rng.normal(0, 0.4, n)
    cols["yaw"] = cols["yaw"] + rng.normal(0, 0.2, n)
    cols["vx"] = np.nan_to_num(cols["vx"]) + rng.normal(0, 0.5, n)
    cols["vy"] = np.nan_to_num(cols["vy"]) + rng.normal(0, 0.5, n)
    cols["score"] = rng.uniform(0.3, 1.0, n)
    samples, counts = np.unique(cols["sample_token"].astype(str), return_counts=True)
    sample_index = {s: i for i, s in enumerate(samples)}
    extra = np.maximum(preds_per_sample - counts, 0)
    fp_sample = np.repeat(samples, extra)
    # False positives scattered around each sample's true detections (the ego is near their mean).
    centre = np.zeros((len(samples), 2))
    np.add.at(centre, [sample_index[s] for s in cols["sample_token"]], np.stack([cols["x"], cols["y"]], 1))
    centre /= counts[:, None]
    m = len(fp_sample)
    fp_centre = centre[[sample_index[s] for s in fp_sample]]
    classes = np.unique(gt.col("label").astype(str))
    attr_by_label = {lab: a for lab, a in zip(gt.col("label"), gt.col("attribute"))}
    fp_label = rng.choice(classes, m)
    fp = {
        "sample_token": fp_sample,
        "label": fp_label,
        "x": fp_centre[:, 0] + rng.uniform(-45, 45, m),
        "y": fp_centre[:, 1] + rng.uniform(-45, 45, m),
        "z": rng.uniform(0, 2, m),
        "length": rng.uniform(0.5, 5, m),
        "width": rng.uniform(0.5, 2.5, m),
        "height": rng.uniform(0.5, 3, m),
        "yaw": rng.uniform(-np.pi, np.pi, m),
        "vx": rng.normal(0, 1, m),
        "vy": rng.normal(0, 1, m),
        "attribute": np.array([attr_by_label[lab] for lab in fp_label], dtype=object),
        "score": rng.uniform(0.0, 0.6, m),
    }
    merged = {
        c: np.concatenate(
            [
                np.asarray(cols[c], dtype=object if c in ("sample_token", "label", "attribute") else np.float64),
                np.asarray(fp[c], dtype=object if c in ("sample_token", "label", "attribute") else np.float64),
            ]
        )
        for c in cols
    }
    return table_from_columns(merged, TableKind.BOXES3D, frame=gt.frame, taxonomy=gt.taxonomy, samples=gt.samples)


def whole_process(
    scenes: int, preds_per_sample: int, repeats: int, keep: Path | None, world: Path | None = None
) -> None:
    from lt3d.convert.nuscenes_json import write_nuscenes_results

    with tempfile.TemporaryDirectory(prefix="lt3d-bench-eval-") as tmp:
        tmp = Path(tmp)
        if keep is not None:
            keep.mkdir(parents=True)
            tmp = keep
        if world is None:
            world = tmp / "world"
            # The official lists name 150 val and 150 test scenes: a world beyond 750 scenes gives
            # val its 150 and no test split (the default fractions would ask for more names).
            splits = [] if scenes <= 750 else ["--splits", f"{scenes - 150},150,0"]
            t_synth = timed_process(
                [
                    LT3D_FUSE,
                    "synth",
                    "-o",
                    str(world),
                    "--scenes",
                    str(scenes),
                    *splits,
                    "--samples-per-scene",
                    "40",
                    "--tables-only",
                    "--workers",
                    "2",
                ]
            )
            made = f"made in {t_synth:.0f} s"
        else:
            made = f"given: {world}"
        gt_dir = tmp / "gt"
        gt_cmd = [LT3D_FUSE, "gt", "--dataroot", str(world), "--split", "val", "--taxonomy", "nuscenes", "-o"]
        t_gt = timed_process([*gt_cmd, str(gt_dir)])
        pred = noisy_detections(gt_dir / "gt.parquet", preds_per_sample, seed=0)
        results = tmp / "results.json"
        write_nuscenes_results(pred, results)
        n_samples = len(pred.samples)
        print(
            f"whole process: tables-only world of {scenes} scenes x 40 samples ({made}); "
            f"val split {n_samples} samples, {len(pred)} predictions ({preds_per_sample}/sample), "
            f"results JSON {results.stat().st_size / 2**20:.0f} MiB",
            flush=True,
        )
        ours_cmd = [
            LT3D_FUSE,
            "eval",
            "--gt",
            str(gt_dir),
            "--pred",
            str(results),
            "--protocol",
            "nuscenes",
            "--no-plots",
            "-q",
            "-o",
        ]
        t_ours = []
        for r in range(repeats):
            t_ours.append(timed_process([*ours_cmd, str(tmp / f"ours{r}")]))
        t_ours_med = float(np.median(t_ours))
        # The figures a user gets by default (the summary set) and all of them, against --no-plots.
        plots_cmd = [
            LT3D_FUSE,
            "eval",
            "--gt",
            str(gt_dir),
            "--pred",
            str(results),
            "--protocol",
            "nuscenes",
            "-q",
            "-o",
        ]
        t_plots = float(np.median([timed_process([*plots_cmd, str(tmp / f"plots{r}")]) for r in range(repeats)]))
        t_all = timed_process([*plots_cmd[:-1], "--plots", "all", "-o", str(tmp / "plots_all")])
        print(
            f"  with its default figures (`eval` without --no-plots: the summary set) {t_plots:.2f} s = "
            f"{t_plots / t_ours_med:.2f}x the --no-plots run (target <= 1.5x); `--plots all` (+ per-class curves) "
            f"{t_all:.2f} s = {t_all / t_ours_med:.2f}x",
            flush=True,
        )
        t_gt_again = timed_process([*gt_cmd, str(tmp / "gt_again")])
        print(
            f"  ours `lt3d-fuse eval --protocol nuscenes` (results JSON -> metrics_summary.json): "
            f"{t_ours_med:.2f} s (median of {repeats}); `lt3d-fuse gt` export once: {t_gt_again:.2f} s "
            f"(first, cold: {t_gt:.2f} s)",
            flush=True,
        )
        t_decode = float(
            np.median(
                [
                    float(
                        subprocess.run(
                            [sys.executable, "-c", JSON_DECODE, str(results)],
                            check=True,
                            capture_output=True,
                            text=True,
                        ).stdout
                    )
                    for _ in range(repeats)
                ]
            )
        )
        print(
            "  floor: reading and decoding the results JSON alone (the reader's msgspec structs, in a fresh process) "
            f"{t_decode:.2f} s",
            flush=True,
        )
        parts = np.median(
            [
                [
                    float(v)
                    for v in subprocess.run(
                        [sys.executable, "-c", EVAL_PARTS, str(gt_dir), str(results)],
                        check=True,
                        capture_output=True,
                        text=True,
                    ).stdout.split()
                ]
                for _ in range(repeats)
            ],
            axis=0,
        )
        print(
            "  its steps, timed inside one fresh process (median of {}): imports {:.2f} s, GT_DIR read {:.2f} s, "
            "results JSON read and checked {:.2f} s, evaluation {:.2f} s, report written {:.2f} s".format(
                repeats, *parts
            ),
            flush=True,
        )
        t_dev = timed_process([sys.executable, "-c", DEVKIT_WHOLE, str(world), str(results), str(tmp / "devkit")])
        ours = json.loads((tmp / "ours0" / "metrics_summary.json").read_text())
        theirs = json.loads((tmp / "devkit" / "metrics_summary.json").read_text())
        # mAP is exact; NDS agrees to ~1e-8 because the Boxes3D schema stores sizes and velocities as
        # float32 (ASE/AVE move in the 8th digit), where the devkit keeps the JSON's float64.
        same = abs(ours["mean_ap"] - theirs["mean_ap"]) < 1e-12 and abs(ours["nd_score"] - theirs["nd_score"]) < 1e-6
        print(
            f"  devkit NuScenes(...) + NuScenesEval(...).main(): {t_dev:.1f} s; mAP ours {ours['mean_ap']:.6f} "
            f"devkit {theirs['mean_ap']:.6f}, NDS ours {ours['nd_score']:.6f} devkit {theirs['nd_score']:.6f} "
            f"(differences {ours['mean_ap'] - theirs['mean_ap']:.1e} / {ours['nd_score'] - theirs['nd_score']:.1e}) "
            f"(mAP equal, NDS within 1e-6: {same})"
        )
        print(
            f"  ratio devkit / ours, whole process: {t_dev / t_ours_med:.0f}x "
            f"(with our gt export counted too: {t_dev / (t_ours_med + t_gt_again):.0f}x)",
            flush=True,
        )


def kernels(args) -> None:
    from lt3d.eval import evaluate, load_config
    from lt3d.sim.cases import make_case

    # Warm the numba cache so compile time is not timed (first import compiles once per install).
    warm = make_case(n_samples=5, seed=99)
    evaluate(warm.gt, warm.pred, "nuscenes-lt3d", frames=warm.frames)

    t0 = time.perf_counter()
    case = make_case(
        n_samples=args.samples,
        gt_per_sample=30,
        preds_per_sample=500,
        taxonomy="nuscenes-lt3d",
        seed=0,
        tie_fraction=0.05,
    )
    print(
        f"in-process kernels: {args.samples} samples, {len(case.gt)} GT, {len(case.pred)} predictions, "
        f"18 classes (generated in {time.perf_counter() - t0:.1f} s)"
    )
    rss_before = rss_gib()
    t_lt3d, report = median_time(
        lambda: evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=case.frames, bike_racks=case.bike_racks),
        args.repeats,
    )
    print(
        f"  ours nuscenes-lt3d full report: {t_lt3d:.2f} s, mAP {report.mean_ap:.4f}, "
        f"peak RSS {rss_gib():.2f} GiB (before: {rss_before:.2f} GiB)"
    )
    full_report_process(case, report.mean_ap, t_lt3d, args.repeats)
    # The scene bootstrap at val scale: 40 keyframes a scene, as nuScenes has
    scenes = np.array([f"scene-{i // 40:04d}" for i in range(len(case.frames))], dtype=object)
    frames = case.frames.with_column("scene", scenes)
    t0 = time.perf_counter()
    boot = evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=frames, bike_racks=case.bike_racks, bootstrap=1000)
    t_boot = time.perf_counter() - t0
    print(
        f"  the same report with 1000 scene-bootstrap replicates ({len(set(scenes))} scenes): {t_boot:.2f} s = "
        f"{t_boot / t_lt3d:.1f}x the plain report (one pass over {len(case.pred)} ranked predictions x 4 "
        f"thresholds x 3 LCA levels a replicate); All 95% {boot.ci('All')[0]:.4f}..{boot.ci('All')[1]:.4f}",
        flush=True,
    )
    nus = make_case(
        n_samples=args.samples, gt_per_sample=30, preds_per_sample=500, taxonomy="nuscenes", seed=1, tie_fraction=0.05
    )
    cfg = load_config("nuscenes")
    t_ours, full = median_time(
        lambda: evaluate(nus.gt, nus.pred, cfg, frames=nus.frames, bike_racks=nus.bike_racks), args.repeats
    )
    print(f"  ours nuscenes metric: {t_ours:.2f} s, mAP {full.mean_ap:.4f}, NDS {full.nd_score:.4f}", flush=True)
    devkit_parts(nus, cfg, args)


# A fresh process that runs a command and prints its peak RSS (GiB): RUSAGE_CHILDREN of a wrapper
# that has waited for nothing else is that one command's peak.
PEAK_RSS = """
import resource, subprocess, sys
proc = subprocess.run(sys.argv[1:], capture_output=True, text=True)
if proc.returncode:
    sys.exit(proc.stderr[-2000:])
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20)
"""


# What any evaluator of a GT_DIR and a predictions Parquet pays: Python's start and the inputs read
# with pyarrow into Arrow tables (no conversion to numpy, no checks), in a fresh process.
READ_FLOOR = """
import sys
import pyarrow.parquet as pq
for path in sys.argv[1:]:
    pq.read_table(path)
"""


def full_report_process(case, mean_ap: float, t_in_process: float, repeats: int) -> None:
    """The same full report as a user runs it: the case written as a GT_DIR and a predictions
    Parquet (ours, with declared samples, and the same table written by pandas, without lt3d's
    metadata), then ``lt3d-fuse eval --protocol nuscenes-lt3d --no-plots`` in fresh processes.
    """
    from lt3d.tables.gt_dir import GTDir, write_gt_dir
    from lt3d.tables.io import write_parquet

    with tempfile.TemporaryDirectory(prefix="lt3d-bench-report-") as tmp:
        tmp = Path(tmp)
        write_gt_dir(tmp / "gt", GTDir(gt=case.gt, frames=case.frames, bike_racks=case.bike_racks))
        write_parquet(case.pred, tmp / "pred.parquet")
        cmd = [
            LT3D_FUSE,
            "eval",
            "--gt",
            str(tmp / "gt"),
            "--pred",
            str(tmp / "pred.parquet"),
            "--protocol",
            "nuscenes-lt3d",
            "--no-plots",
            "-q",
            "-o",
        ]
        times, peaks = [], []
        for r in range(repeats):
            t0 = time.perf_counter()
            out = subprocess.run(
                [sys.executable, "-c", PEAK_RSS, *cmd, str(tmp / f"out{r}")], capture_output=True, text=True
            )
            times.append(time.perf_counter() - t0)
            if out.returncode:
                raise SystemExit(f"lt3d-fuse eval failed:\n{out.stderr[-2000:]}")
            peaks.append(float(out.stdout.split()[-1]))
        written = json.loads((tmp / "out0" / "metrics_summary.json").read_text())["mean_ap"]
        t_cmd = float(np.median(times))
        inputs = [str(p) for p in sorted((tmp / "gt").glob("*.parquet"))] + [str(tmp / "pred.parquet")]
        t_read = float(np.median([timed_process([sys.executable, "-c", READ_FLOOR, *inputs]) for _ in range(repeats)]))
        print(
            f"  the same report as a whole process (`lt3d-fuse eval --protocol nuscenes-lt3d --no-plots` on the "
            f"case written as Parquet): {t_cmd:.2f} s (median of {repeats}), peak RSS {max(peaks):.2f} GiB, "
            f"mAP equal to in-process: {written == mean_ap}; whole process / in-process = "
            f"{t_cmd / t_in_process:.2f}",
            flush=True,
        )
        print(
            f"  floor: a fresh Python reading the same {len(inputs)} Parquet inputs with pyarrow alone {t_read:.2f} s; "
            f"the report / that floor = {t_cmd / t_read:.2f}x (target <= 3x)",
            flush=True,
        )
        write_plain_parquet(case.pred, tmp / "plain.parquet")
        plain_cmd = [*cmd[:5], str(tmp / "plain.parquet"), *cmd[6:]]
        t_plain = float(np.median([timed_process([*plain_cmd, str(tmp / f"plain{r}")]) for r in range(repeats)]))
        plain_inputs = [*inputs[:-1], str(tmp / "plain.parquet")]
        t_read_plain = float(
            np.median([timed_process([sys.executable, "-c", READ_FLOOR, *plain_inputs]) for _ in range(repeats)])
        )
        print(
            f"  the same report on the predictions as pandas writes them (no declared samples): {t_plain:.2f} s; "
            f"its read floor {t_read_plain:.2f} s; report / floor = {t_plain / t_read_plain:.2f}x (target <= 3x)",
            flush=True,
        )


# The floor of an `eval` of a GT_DIR and a predictions Parquet: the interpreter, the evaluator's
# imports and the inputs read with pyarrow (no conversion, no checks), in a fresh process.
EVAL_FLOOR = """
import sys
import pyarrow.parquet as pq
import lt3d.eval.evaluate, lt3d.tables.gt_dir, lt3d.convert.formats
for path in sys.argv[1:]:
    pq.read_table(path)
"""


def write_plain_parquet(table, path: Path) -> None:
    """The table as the data-science stack writes it: pandas' to_parquet, no lt3d metadata (no
    declared samples, kind, frame or taxonomy).
    """
    table.to_pandas().to_parquet(path, index=False)


def bootstrap_and_plain(args) -> None:
    """`eval --bootstrap 1000` against plain `eval` at 600 samples (whole processes and in-process),
    and `eval` on a plain pandas-written Parquet against its floor, in one run.
    """
    from lt3d.eval import evaluate
    from lt3d.sim.cases import make_case
    from lt3d.tables.gt_dir import GTDir, write_gt_dir
    from lt3d.tables.io import write_parquet

    case = make_case(
        n_samples=600, gt_per_sample=30, preds_per_sample=200, taxonomy="nuscenes-lt3d", seed=0, tie_fraction=0.05
    )
    scenes = np.array([f"scene-{i // 40:04d}" for i in range(len(case.frames))], dtype=object)  # 40 keyframes a scene
    frames = case.frames.with_column("scene", scenes)
    warm = make_case(n_samples=8, seed=99)
    evaluate(warm.gt, warm.pred, "nuscenes-lt3d", frames=warm.frames, bootstrap=2)  # numba's cache, not timed
    t_plain, report = median_time(
        lambda: evaluate(case.gt, case.pred, "nuscenes-lt3d", frames=frames, bike_racks=case.bike_racks), args.repeats
    )
    t_boot, boot = median_time(
        lambda: evaluate(
            case.gt, case.pred, "nuscenes-lt3d", frames=frames, bike_racks=case.bike_racks, bootstrap=1000
        ),
        args.repeats,
    )
    print(
        f"bootstrap: 600 samples (15 scenes of 40), {len(case.pred)} predictions, nuscenes-lt3d (18 classes, "
        f"4 thresholds, LCA 0/1/2)",
        flush=True,
    )
    print(
        f"  in-process: plain evaluation {t_plain:.2f} s; with 1000 scene-bootstrap replicates {t_boot:.2f} s = "
        f"{t_boot / t_plain:.1f}x (All {report.groups['All']:.4f}, 95% [{boot.ci('All')[0]:.4f}, "
        f"{boot.ci('All')[1]:.4f}])",
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix="lt3d-bench-boot-") as tmp:
        tmp = Path(tmp)
        write_gt_dir(tmp / "gt", GTDir(gt=case.gt, frames=frames, bike_racks=case.bike_racks))
        write_parquet(case.pred, tmp / "pred.parquet")
        write_plain_parquet(case.pred, tmp / "plain.parquet")
        base = [LT3D_FUSE, "eval", "--gt", str(tmp / "gt"), "--protocol", "nuscenes-lt3d", "-q"]

        def whole(pred: str, *extra: str) -> float:
            return float(
                np.median(
                    [
                        timed_process(
                            [*base, "--pred", str(tmp / pred), *extra, "-o", str(tmp / f"out{r}{pred}{len(extra)}")]
                        )
                        for r in range(args.repeats)
                    ]
                )
            )

        t_eval = whole("pred.parquet", "--no-plots")
        t_eval_boot = whole("pred.parquet", "--no-plots", "--bootstrap", "1000")
        print(
            f"  whole process `eval --no-plots`: {t_eval:.2f} s; with `--bootstrap 1000`: {t_eval_boot:.2f} s = "
            f"{t_eval_boot / t_eval:.2f}x (target <= 5x)",
            flush=True,
        )
        inputs = [str(p) for p in sorted((tmp / "gt").glob("*.parquet"))]
        floor = float(
            np.median(
                [
                    timed_process([sys.executable, "-c", EVAL_FLOOR, *inputs, str(tmp / "plain.parquet")])
                    for _ in range(args.repeats)
                ]
            )
        )
        t_plainfile = whole("plain.parquet", "--no-plots")
        t_plainfile_plots = whole("plain.parquet")
        print(
            f"  plain Parquet (pandas to_parquet, no declared samples): `eval --no-plots` {t_plainfile:.2f} s, "
            f"with its default figures {t_plainfile_plots:.2f} s; our own table {t_eval:.2f} s",
            flush=True,
        )
        print(
            f"  floor (interpreter, the evaluator's imports, the inputs read by pyarrow) {floor:.2f} s: "
            f"`eval --no-plots` on plain Parquet / floor = {t_plainfile / floor:.2f}x (target <= 2x)",
            flush=True,
        )


def devkit_parts(nus, cfg, args) -> None:
    from dataclasses import replace

    from support.devkit_bridge import run_devkit

    from lt3d.eval import evaluate

    tokens = set(nus.frames.col("sample_token")[: args.devkit_samples])
    keep = lambda t: np.isin(t.col("sample_token").astype(str), list(tokens))  # noqa: E731
    order = tuple(nus.frames.col("sample_token")[: args.devkit_samples])
    gt = replace(nus.gt.filter(keep(nus.gt)), samples=tuple(sorted(tokens)))
    pred = replace(nus.pred.filter(keep(nus.pred)), samples=order)
    frames, racks = nus.frames.filter(keep(nus.frames)), nus.bike_racks.filter(keep(nus.bike_racks))
    t_ours, ours = median_time(lambda: evaluate(gt, pred, cfg, frames=frames, bike_racks=racks), args.repeats)
    timings: dict[str, float] = {}
    theirs, _ = run_devkit(gt, pred, frames, racks, cfg, timings)
    parts = ", ".join(f"{k} {v:.2f} s" for k, v in timings.items())
    print(
        f"devkit parts on {args.devkit_samples} samples ({len(pred)} predictions), through the test bridge: {parts}; "
        f"ours in-process {t_ours:.3f} s (same mAP: {abs(ours.mean_ap - theirs['mean_ap']) < 1e-9}); "
        f"DetectionEval.evaluate / ours: {timings['DetectionEval.evaluate'] / t_ours:.0f}x"
    )


# numba's one-off cost in a fresh process: import it and make the first call of a cached kernel.
NUMBA_START = """
import time
import numpy as np
import lt3d.eval
t0 = time.perf_counter()
from lt3d.eval.matching_kernels import nearest_by_lca_kernel
z = np.zeros(1, np.int64)
nearest_by_lca_kernel(
    z, np.zeros((1, 3)), z, np.zeros(2, np.int64), np.zeros((0, 3)), z[:0], np.zeros((1, 1), np.int64), False
)
print(time.perf_counter() - t0)
"""


def matching_break_even(repeats: int) -> None:
    """The evaluator's two matchers on cases of growing size (in-process, numba warm), next to
    numba's one-off start-up in a fresh process: numpy is the faster choice while its time is
    below numba's time plus that start-up.
    """
    import lt3d.eval.matching as matching
    from lt3d.eval import load_config
    from lt3d.eval.inputs import prepare_inputs
    from lt3d.sim.cases import make_case

    subprocess.run([sys.executable, "-c", NUMBA_START], capture_output=True, check=True)  # the cache is written
    start = float(
        np.median(
            [
                float(
                    subprocess.run(
                        [sys.executable, "-c", NUMBA_START], capture_output=True, text=True, check=True
                    ).stdout
                )
                for _ in range(max(repeats, 5))
            ]
        )
    )
    print(f"matching: numba import + first cached-kernel call in a fresh process {start:.2f} s (median)", flush=True)
    cfg = load_config("nuscenes")
    eye = np.eye(len(cfg.class_names), dtype=bool)
    thresholds = np.array([0.5, 1.0, 2.0, 4.0])
    old = matching.BACKEND
    try:
        for n_samples in (150, 300, 600, 1200, 2400):
            case = make_case(n_samples=n_samples, gt_per_sample=40, preds_per_sample=200, taxonomy="nuscenes", seed=0)
            inputs = prepare_inputs(case.gt, case.pred, cfg, case.frames, case.bike_racks)
            offsets = matching.sample_offsets(inputs.gt, len(inputs.sample_tokens))
            pairs = len(inputs.pred) * int(np.diff(offsets).max()) * len(thresholds)
            times = {}
            for backend in ("numpy", "numba"):
                matching.BACKEND = backend

                def run():
                    return matching.greedy_match(
                        inputs.pred, inputs.gt, len(inputs.sample_tokens), eye, thresholds, False
                    )

                run()
                times[backend] = median_time(run, repeats)[0]
            print(
                f"  {n_samples} samples, {len(inputs.pred)} predictions, {pairs:.1e} candidate evaluations: numpy "
                f"{times['numpy']:.3f} s, numba warm {times['numba']:.3f} s (+{start:.2f} s start-up once per "
                f"process): numpy is {'faster' if times['numpy'] < times['numba'] + start else 'slower'}",
                flush=True,
            )
    finally:
        matching.BACKEND = old


def startup(repeats: int) -> None:
    """Start-up, whole processes, median of ``repeats``: ``lt3d-fuse --help`` next to the bare
    interpreter and to importing the evaluator (numpy, pyarrow, numba).
    """
    bare = float(np.median([timed_process([sys.executable, "-c", "pass"]) for _ in range(repeats)]))
    help_s = float(np.median([timed_process([LT3D_FUSE, "--help"]) for _ in range(repeats)]))
    imports = float(
        np.median(
            [
                timed_process([sys.executable, "-c", "import lt3d.eval.evaluate, lt3d.tables.gt_dir"])
                for _ in range(repeats)
            ]
        )
    )
    # The floors no CLI of ours goes below: typer (which `--help` needs to build its page) and the
    # array libraries every table command reads with, each imported in a bare interpreter.
    typer_s = float(np.median([timed_process([sys.executable, "-c", "import typer"]) for _ in range(repeats)]))
    arrays_s = float(
        np.median([timed_process([sys.executable, "-c", "import numpy, pyarrow.parquet"]) for _ in range(repeats)])
    )
    print(
        f"start-up (median of {repeats}, whole processes): `lt3d-fuse --help` {help_s:.3f} s = "
        f"{help_s / bare:.1f}x bare `python -c pass` {bare:.3f} s (target <= 3x); floor `python -c 'import typer'` "
        f"{typer_s:.3f} s = {typer_s / bare:.1f}x; --help above that floor {help_s - typer_s:.3f} s",
        flush=True,
    )
    print(
        f"  importing the evaluator and the GT reader {imports:.3f} s, {imports - bare:.3f} s of it the imports "
        f"(target <= 0.3 s); floor `import numpy, pyarrow.parquet` {arrays_s:.3f} s ({arrays_s - bare:.3f} s of "
        f"imports)",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--full",
        action="store_true",
        help="whole processes at val scale (850 scenes, 150 of them val); default 75 scenes (15 val)",
    )
    parser.add_argument("--scenes", type=int, help="world size for the whole-process section (overrides --full)")
    parser.add_argument("--preds-per-sample", type=int, default=200)
    parser.add_argument("--samples", type=int, default=6019, help="in-process kernel case size")
    parser.add_argument("--devkit-samples", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per measurement (median)")
    parser.add_argument("--skip-kernels", action="store_true")
    parser.add_argument("--keep", type=Path, help="a new folder to keep the whole-process files in")
    parser.add_argument(
        "--world",
        type=Path,
        help="an existing tables-only world for the whole-process section (`lt3d-fuse synth "
        "--tables-only --samples-per-scene 40 --scenes N`, N as --scenes/--full say) instead "
        "of making one",
    )
    parser.add_argument(
        "--sections",
        default="startup,whole,kernels",
        help="comma-separated subset of startup, whole, kernels, matching (the numpy/numba "
        "matcher break-even; not in the default)",
    )
    args = parser.parse_args()
    sections = set(args.sections.split(","))
    if args.skip_kernels:
        sections.discard("kernels")
    print(f"{os.cpu_count()} CPUs; python {sys.version.split()[0]}", flush=True)
    print(compile_lt3d(), flush=True)
    if "startup" in sections:
        startup(max(args.repeats, 11))
    if "whole" in sections:
        whole_process(
            args.scenes or (850 if args.full else 75), args.preds_per_sample, args.repeats, args.keep, args.world
        )
    if "kernels" in sections:
        kernels(args)
    if "bootstrap" in sections:
        bootstrap_and_plain(args)
    if "matching" in sections:
        matching_break_even(args.repeats)


if __name__ == "__main__":
    main()

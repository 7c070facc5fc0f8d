"""``lt3d-fuse demo``: the quick start's main job on an embedded default.

Generates a small synthetic long-tailed world (nuScenes format), exports its GT, simulates a
LiDAR, an RGB (monocular 3D) and a 2D detector on it (no trained detectors exist yet), picks the
filter radius with a sweep on the train scenes, filters and rescores the val scenes, evaluates
every step and prints what fusion changed per Many/Medium/Few group.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from lt3d.cli import app
from lt3d.errors import LT3DError

SWEEP_RADII_M = (1.0, 2.0, 4.0, 8.0, 16.0)
GROUPS = ("Many", "Medium", "Few", "All")


def _export_splits(data_root: Path, output: Path, scenes: int) -> tuple:
    """GT_DIRs of the train and val scenes; returns (dataset, {split: GTDir})."""
    from lt3d.data.gt_dir import GTDir, write_gt_dir
    from lt3d.data.nuscenes import NuScenesDataset

    ds = NuScenesDataset(data_root, "v1.0-mini" if scenes <= 10 else "v1.0-trainval")
    splits = {}
    for split in ("train", "val"):
        tables = ds.gt_tables(ds.split_samples(split), "nuscenes-lt3d")
        splits[split] = GTDir(tables["gt"], tables["frames"], tables["cameras"], tables["bike_racks"])
        write_gt_dir(output / f"gt_{split}", splits[split])
    return ds, splits


def _simulate_detectors(splits: dict, output: Path, seed: int) -> dict:
    """{split: (lidar, rgb, boxes2d)} simulated on each split's GT, written to output/detections."""
    from lt3d.sim.detectors import World, simulate_2d, simulate_lidar, simulate_rgb
    from lt3d.tables import write_parquet

    detections = {}
    for offset, (split, gtd) in enumerate(splits.items()):
        world = World(gt=gtd.gt, frames=gtd.frames, cameras=gtd.cameras, bike_racks=gtd.bike_racks)
        base = seed + 100 * offset
        detections[split] = (simulate_lidar(world, seed=base + 1), simulate_rgb(world, seed=base + 2),
                             simulate_2d(world, seed=base + 3))
        for name, table in zip(("lidar", "rgb", "boxes2d"), detections[split]):
            write_parquet(table, output / "detections" / f"{name}_{split}.parquet")
    return detections


def _print_results(results: dict, n_samples: int) -> None:
    from rich.console import Console
    from rich.table import Table as RichTable

    table = RichTable(title=f"LT3D mAP % (nuscenes-lt3d, LCA=0) on the {n_samples} val samples; simulated detectors")
    table.add_column("method")
    for group in (*GROUPS, "NDS"):
        table.add_column(group, justify="right")
    for name, summary in results.items():
        groups = summary["lt3d"]["groups"]
        table.add_row(name, *[f"{100 * groups[g]['0']:.1f}" for g in GROUPS], f"{100 * summary['nd_score']:.1f}")
    Console(width=140).print(table)


@app.command("demo")
def demo_command(
    output: Annotated[Path, typer.Option("-o", "--output", help="Folder for the world, tables, reports and plots.")] = Path("demo-out"),
    *,
    scenes: Annotated[int, typer.Option(help="Synthetic scenes.")] = 10,
    samples_per_scene: Annotated[int, typer.Option(help="Keyframes per scene.")] = 20,
    seed: Annotated[int, typer.Option(help="Seed of the world and the simulated detectors.")] = 0,
    workers: Annotated[int, typer.Option(help="Processes for world generation and the sweep.")] = 2,
) -> None:
    """Synthetic world -> GT -> simulated LiDAR/RGB/2D detections -> sweep, filter, rescore, eval."""
    from dataclasses import replace

    from lt3d.cli.progress import stage_progress
    from lt3d.data.render import render_sample
    from lt3d.data.synth import SynthConfig, generate
    from lt3d.eval import evaluate, load_config
    from lt3d.eval.plots import write_plots
    from lt3d.fusion import Evidence, Filter, Rescore
    from lt3d.fusion.sweep import plot_sweep, sweep_csv, sweep_radii
    from lt3d.tables import write_parquet
    from lt3d.tables.io import write_text

    if output.exists() and any(output.iterdir()):
        raise LT3DError(f"{output}: exists and is not empty; choose a new folder or remove it")
    start = time.time()
    cfg = load_config("nuscenes-lt3d")
    with stage_progress("demo", total=10) as say:
        say("generating the synthetic world")
        generate(output / "synth", SynthConfig(scenes=scenes, samples_per_scene=samples_per_scene, seed=seed,
                                               sweeps=2, image_scale=0.5, workers=workers))
        say("exporting ground truth")
        ds, splits = _export_splits(output / "synth", output, scenes)
        say("simulating detectors")
        detections = _simulate_detectors(splits, output, seed)
        say("sweeping the filter radius on train")
        base = Filter.from_preset("nuscenes-lt3d")
        train = splits["train"]
        sweep = sweep_radii(*detections["train"][:2], train.gt, train.frames, cfg, list(SWEEP_RADII_M), base,
                            train.bike_racks, workers)
        write_text(output / "sweep" / "sweep.csv", sweep_csv(sweep))
        plot_sweep(sweep, output / "sweep" / "sweep_map.png")
        best = sweep.best_overall() or base.radius_m
        say(f"fusing val (filter at {best:g} m, then rescore)")
        val = splits["val"]
        lidar, rgb, boxes2d = detections["val"]
        filtered = replace(base, radius_m=best)(lidar, Evidence(rgb=rgb)).table
        fused = Rescore()(filtered, Evidence(boxes2d=boxes2d, cameras=val.cameras)).table
        write_parquet(filtered, output / "detections" / "lidar_filtered_val.parquet")
        write_parquet(fused, output / "detections" / "lidar_filtered_rescored_val.parquet")
        runs = {"RGB (simulated monocular 3D)": ("rgb", rgb), "LiDAR (simulated)": ("lidar", lidar),
                f"LiDAR + filter {best:g} m": ("lidar_filter", filtered),
                f"LiDAR + filter {best:g} m + rescore": ("lidar_filter_rescore", fused)}
        results = {}
        for name, (slug, table) in runs.items():
            say(f"evaluating {name}")
            report = evaluate(val.gt, table, cfg, frames=val.frames, bike_racks=val.bike_racks)
            report.write(output / "eval" / slug)
            results[name] = report.summary
        write_plots(report, cfg, output / "eval" / slug / "plots")
        say("rendering a sample")
        samples = list(val.frames.col("sample_token"))
        render_sample(ds, samples[len(samples) // 2], output / "sample.png", gt=val.gt, preds=[("fused", fused)],
                      score_min=0.4)
    _print_results(results, len(samples))
    write_text(output / "demo_summary.json", json.dumps(
        {name: {"groups": s["lt3d"]["groups"], "nd_score": s["nd_score"]} for name, s in results.items()}, indent=1))
    typer.echo(f"filter radius chosen on train by the sweep: {best:g} m; outputs in {output} ({time.time() - start:.0f} s)")

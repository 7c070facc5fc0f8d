"""``lt3d-fuse demo``: the quick start's main job on an embedded default.

Generates a small synthetic long-tailed world (nuScenes format; cached by its parameters, so a
second run reuses it), exports its GT, runs the bundled ``synth-tiny`` detectors on it
(CenterPoint for LiDAR, FCOS3D for monocular 3D, CenterNet2-lite for 2D; ``--train`` retrains
them on the world's train scenes first, ``--simulated`` uses detections simulated from the GT
instead), picks the filter radius with a sweep and calibrates late fusion on the val scenes, then
filters, rescores and late-fuses the test scenes, evaluates every step there and prints what fusion
changed per Many/Medium/Few group.

Held out by construction: the bundled weights were trained on the train scenes of the seed-0
world (``scripts/tools/train_bundled.py``), a scene's content follows its name, and the demo world's
val and test scenes are val and test scenes there too; the evaluator's training-overlap guard
(``lt3d.tables.provenance``) checks it on every evaluation from the detectors' provenance.
"""

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

if TYPE_CHECKING:
    from lt3d.data.synth.config import SynthConfig
    from lt3d.tables.gt_dir import GTDir

import typer

from lt3d.cli.app import app
from lt3d.errors import LT3DError
from lt3d.options import check_ranges, check_seeds

SWEEP_RADII_M = (1.0, 2.0, 4.0, 8.0, 16.0)
GROUPS = ("Many", "Medium", "Few", "All")
# The world the bundled weights were trained on has 10 sweeps and quarter-size images; the demo
# world keeps that structure (the LiDAR presets read 3 sweeps, the camera detectors 400x225 images).
DEMO_SWEEPS = 3
DEMO_IMAGE_SCALE = 0.25
DETECTORS = {"lidar": "centerpoint", "rgb": "fcos3d", "boxes2d": "centernet2"}
# The default world: the bundled weights' 6 train and 2 val scenes as they were, and a test split
# sized for the tail (test scenes cost generation and detection, never training): 12 short scenes
# of 6 keyframes whose classes are drawn with frequencies^0.3, so that every Few class the split
# holds rests on several objects. The bundled weights never saw any of these scenes.
DEMO_SPLITS = (6, 2, 12)
DEMO_TEST_SAMPLES_PER_SCENE = 6
DEMO_TEST_TAIL_BOOST = 0.3
# Scene-bootstrap replicates behind every interval the demo prints.
DEMO_BOOTSTRAP = 1000


def cache_root() -> Path:
    """Where generated worlds are cached: ``$LT3D_CACHE_DIR``, else ``$XDG_CACHE_HOME/lt3d-fuse``."""
    import os

    if os.environ.get("LT3D_CACHE_DIR"):
        return Path(os.environ["LT3D_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "lt3d-fuse"


def cached_world(cfg: "SynthConfig", say: Callable[[str], None]) -> Path:
    """The world of ``cfg`` from the cache, generated (atomically: a temp folder renamed) if absent."""
    import dataclasses
    import hashlib
    import shutil
    import tempfile

    from lt3d.data.synth import generate

    params = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "workers"}
    key = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:12]
    root = cache_root() / "worlds" / f"synth-{cfg.scenes}x{cfg.samples_per_scene}-seed{cfg.seed}-{key}"
    if (root / "world.json").is_file():
        say(f"reusing the cached world {root}")
        return root
    say(f"generating the synthetic world (cached in {root})")
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.", dir=root.parent))
    try:
        generate(tmp, cfg)
        (tmp / "world.json").write_text(json.dumps(params, indent=1))
        if root.exists():  # a half-written world from an interrupted run
            shutil.rmtree(root)
        tmp.rename(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return root


def demo_world_config(
    scenes: int | None,
    samples_per_scene: int,
    test_samples_per_scene: int | None,
    test_tail_boost: float | None,
    seed: int,
    workers: int,
) -> "SynthConfig":
    """The demo's SynthConfig: the default world (``DEMO_SPLITS``, short tail-boosted test scenes)
    unless ``scenes`` asks for a world split by the default fractions.
    """
    from lt3d.data.synth import SynthConfig

    default_world = scenes is None
    if default_world:
        test_samples_per_scene = test_samples_per_scene or DEMO_TEST_SAMPLES_PER_SCENE
        test_tail_boost = DEMO_TEST_TAIL_BOOST if test_tail_boost is None else test_tail_boost
    return SynthConfig(
        scenes=sum(DEMO_SPLITS) if scenes is None else scenes,
        splits=DEMO_SPLITS if default_world else None,
        samples_per_scene=samples_per_scene,
        seed=seed,
        sweeps=DEMO_SWEEPS,
        image_scale=DEMO_IMAGE_SCALE,
        workers=workers,
        test_samples_per_scene=test_samples_per_scene,
        test_tail_boost=test_tail_boost,
    )


def _export_splits(data_root: Path, output: Path, split_names: tuple[str, ...]) -> "tuple[Any, dict[str, GTDir]]":
    """GT_DIRs of the named splits; returns (dataset, {split: GTDir})."""
    from dataclasses import replace

    from lt3d.data.gt2d import project_gt_2d
    from lt3d.data.nuscenes import NuScenesDataset
    from lt3d.data.nuscenes_version import resolve_version
    from lt3d.tables.gt_dir import write_gt_dir

    ds = NuScenesDataset(data_root, resolve_version(data_root, None))
    splits = {}
    for split in split_names:
        tables = ds.split_gt(split, "nuscenes-lt3d")
        splits[split] = replace(tables, gt2d=project_gt_2d(tables.table("gt"), tables.table("cameras")))
        write_gt_dir(output / f"gt_{split}", splits[split])
    return ds, splits


def _simulate_detectors(splits: dict[str, Any], output: Path, seed: int) -> dict[str, Any]:
    """{split: (lidar, rgb, boxes2d)} simulated on each split's GT, written to output/detections."""
    from lt3d.sim.detectors import World, simulate_2d, simulate_lidar, simulate_rgb
    from lt3d.tables import write_parquet

    detections = {}
    for offset, (split, gtd) in enumerate(splits.items()):
        world = World(gt=gtd.gt, frames=gtd.frames, cameras=gtd.cameras, bike_racks=gtd.bike_racks)
        base = seed + 100 * offset
        detections[split] = (
            simulate_lidar(world, seed=base + 1),
            simulate_rgb(world, seed=base + 2),
            simulate_2d(world, seed=base + 3),
        )
        for name, table in zip(("lidar", "rgb", "boxes2d"), detections[split]):
            write_parquet(table, output / "detections" / f"{name}_{split}.parquet")
    return detections


def _train_detectors(world: Path, output: Path, workers: int, say: Callable[[str], None]) -> dict[str, Path]:
    """Train the three detectors' ``tiny`` presets on the world's train split; {role: last.pt}."""
    from lt3d.cli.progress import TrainProgress
    from lt3d.data.datasets import DatasetSplit
    from lt3d.detectors import registry
    from lt3d.detectors.config_overrides import resolve_config
    from lt3d.detectors.contract import TrainRequest
    from lt3d.detectors.engine.train import train

    paths = {}
    for role, name in DETECTORS.items():
        plugin = registry.get(name)
        cfg = resolve_config(plugin, "tiny")
        source = plugin.open_source(cfg, DatasetSplit(dataroot=world, split="train"))
        run = output / "runs" / name
        say(f"training {name} (tiny, about 10 minutes on 2 cores)")
        with TrainProgress() as progress:
            resume = (run / "last.pt").is_file()
            request = TrainRequest(
                name, "tiny", run, workers=workers, resume=resume, progress=progress, say=progress.say
            )
            paths[role] = train(plugin, cfg, source, request)
    return paths


def _trained_detections(
    world: Path,
    output: Path,
    checkpoints: dict[str, str] | dict[str, Path],
    workers: int,
    say: Callable[[str], None],
    split_names: tuple[str, ...],
) -> dict[str, Any]:
    """{split: (lidar, rgb, boxes2d)} from the trained detectors, written to output/detections.
    Each detector runs through its plug-in's hooks (``open_source``, ``detect``), as ``detect`` runs it.
    """
    from lt3d.data.datasets import DatasetSplit
    from lt3d.data.nuscenes_version import resolve_version
    from lt3d.detectors import registry
    from lt3d.detectors.engine.checkpoint import load_checkpoint
    from lt3d.tables import write_parquet

    cks = {role: load_checkpoint(DETECTORS[role], spec) for role, spec in checkpoints.items()}
    version = resolve_version(world, None)
    detections = {}
    for split in split_names:
        sources: dict[
            tuple[str, Any], Any
        ] = {}  # the two camera detectors read the same images at one size: opened once
        tables = []
        # 2D on both splits: late fusion is calibrated on the tuning split, rescoring runs on the other.
        for role in ("lidar", "rgb", "boxes2d"):
            plugin, ck = registry.get(DETECTORS[role]), cks[role]
            key = (plugin.modality, getattr(ck.config, "image_wh", None))
            if key not in sources:
                sources[key] = plugin.open_source(
                    ck.config, DatasetSplit(dataroot=world, version=version, split=split), with_gt=False
                )
            source = sources[key]
            count = "" if plugin.modality == "lidar" else f" ({len(source)} images)"
            say(f"detecting with {DETECTORS[role]} on {split}{count}")
            tables.append(plugin.detect(ck, source, workers=workers))
        detections[split] = tuple(tables)
        for name, table in zip(("lidar", "rgb", "boxes2d"), detections[split]):
            if table is not None:
                write_parquet(table, output / "detections" / f"{name}_{split}.parquet")
    return detections


def _paired_gains(reports: dict[str, Any], base_name: str) -> dict[str, Any]:
    """Each row that fuses the LiDAR table minus the LiDAR row, per group, paired over the same
    scene draws (``lt3d.eval.compare.paired_deltas``).
    """
    from lt3d.eval.compare import paired_deltas

    base = reports[base_name]
    return {
        name: {g: paired_deltas(base, report, 0.95)["groups"][g] for g in GROUPS}
        for name, report in reports.items()
        if name.startswith(base_name) and name != base_name
    }


def _print_results(results: dict[str, Any], gains: dict[str, Any], n_samples: int, what: str, split: str) -> None:
    from rich.console import Console
    from rich.table import Table as RichTable

    from lt3d.eval.numbers import format_ap

    first = next(iter(results.values()))
    boot = first.get("bootstrap")

    def cell(summary: dict[str, Any], group: str) -> str:
        value = format_ap(summary["lt3d"]["groups"][group]["0"], 1, 100)
        if "bootstrap" not in summary:
            return value
        band = summary["bootstrap"]["groups"][group]
        return f"{value} [{format_ap(band['lo'], 1, 100)}, {format_ap(band['hi'], 1, 100)}]"

    objects = first["lt3d"].get("num_objects", {})
    members = {**first["lt3d"].get("group_definition", {}), "All": list(first["lt3d"]["num_gt"])}
    counts = {g: sum(objects.get(c) or 0 for c in members.get(g, [])) for g in GROUPS}
    caption = f"group means average the classes with {split} GT (n/a: none has any)"
    if boot is not None:
        caption += (
            f"; [95% interval]: scene bootstrap, {boot['replicates']} draws of the {boot['num_scenes']} {split} scenes"
        )
    table = RichTable(
        title=f"LT3D mAP % (nuscenes-lt3d, LCA=0) on the {n_samples} held-out {split} samples; {what}", caption=caption
    )
    table.add_column("method")
    for group in GROUPS:
        table.add_column(f"{group} ({counts[group]} obj.)", justify="right")
    table.add_column("NDS", justify="right")
    for name, summary in results.items():
        table.add_row(name, *[cell(summary, g) for g in GROUPS], f"{100 * summary['nd_score']:.1f}")
    console = Console(width=170)
    console.print(table)
    if gains:
        paired = RichTable(
            title="gain over the LiDAR row, AP points, paired over the same scene draws [95% interval]",
            caption="P: share of draws in which the fused row is better",
        )
        paired.add_column("method")
        for group in GROUPS:
            paired.add_column(group, justify="right")
        for name, row in gains.items():
            paired.add_row(
                name,
                *[
                    f"{format_ap(d['delta'], 1, 100)} [{format_ap(d['lo'], 1, 100)}, "
                    f"{format_ap(d['hi'], 1, 100)}] P {d['p_better']:.2f}"
                    for d in row.values()
                ],
            )
        console.print(paired)
    if boot is not None:
        for where, note in boot["notes"].items():
            console.print(f"note ({where}): {note}")


@app.command("demo")
def demo_command(
    output: Annotated[Path, typer.Option("-o", "--output", help="Folder for the tables, reports and plots.")] = Path(
        "demo-out"
    ),
    *,
    scenes: Annotated[
        int | None,
        typer.Option(
            help="Synthetic scenes, split by the default fractions (60/20/20 %), instead of the default world "
            "(6 train, 2 val, 12 short tail-boosted test scenes)."
        ),
    ] = None,
    samples_per_scene: Annotated[int, typer.Option(help="Keyframes per scene.")] = 20,
    test_samples_per_scene: Annotated[
        int | None,
        typer.Option(help="Keyframes per test scene [default: 6 in the default world, else --samples-per-scene]."),
    ] = None,
    test_tail_boost: Annotated[
        float | None,
        typer.Option(help="Class-frequency exponent of the test scenes [default: 0.3 in the default world, else 1]."),
    ] = None,
    bootstrap: Annotated[
        int, typer.Option(help="Scene-bootstrap replicates behind the printed intervals (0: none).")
    ] = DEMO_BOOTSTRAP,
    seed: Annotated[int, typer.Option(help="Seed of the world (and of the simulated detectors).")] = 0,
    workers: Annotated[int, typer.Option(help="Processes for world generation, data loading and the sweep.")] = 2,
    train: Annotated[bool, typer.Option("--train", help="Retrain the three detectors (tiny presets) first.")] = False,
    simulated: Annotated[
        bool, typer.Option("--simulated", help="Detections simulated from the GT instead of trained detectors.")
    ] = False,
    dataroot: Annotated[
        Path | None, typer.Option(help="A nuScenes-format dataroot to use instead of the synthetic world.")
    ] = None,
    tune_split: Annotated[
        str, typer.Option(help="Split the filter radius and the late-fusion calibration are chosen on.")
    ] = "val",
    eval_split: Annotated[str, typer.Option(help="Held-out split every method is reported on.")] = "test",
) -> None:
    """Synthetic world -> GT -> CenterPoint / FCOS3D / CenterNet2-lite -> sweep, filter, rescore, eval."""
    from dataclasses import replace

    from lt3d.cli.progress import stage_progress
    from lt3d.data.render import render_sample
    from lt3d.eval import evaluate, load_config
    from lt3d.eval.numbers import json_safe
    from lt3d.eval.plots import write_plots
    from lt3d.files import removed_on_failure, write_text
    from lt3d.fusion import Evidence, Filter, LateFusion, Rescore
    from lt3d.fusion.calibration_fit import fit_coordinate
    from lt3d.fusion.sweep import sweep_radii
    from lt3d.tables import write_parquet

    if output.exists() and any(output.iterdir()):
        raise LT3DError(f"{output}: exists and is not empty; choose a new folder or remove it")
    check_seeds({"--seed": seed})
    check_ranges(
        {
            "--scenes": (scenes, 3),
            "--samples-per-scene": (samples_per_scene, 1),
            "--workers": (workers, 0),
            "--test-samples-per-scene": (test_samples_per_scene, 1),
            "--bootstrap": (bootstrap, 0),
        }
    )
    if test_tail_boost is not None and not (0 < test_tail_boost < float("inf")):
        raise LT3DError(f"--test-tail-boost must be a finite number > 0, got {test_tail_boost}")
    if train and simulated:
        raise LT3DError("--train and --simulated exclude each other")
    if tune_split == eval_split:
        raise LT3DError(
            f"--tune-split and --eval-split are both '{eval_split}': settings chosen on the reported "
            f"split would not be held out"
        )
    if train and "train" in (tune_split, eval_split):
        raise LT3DError("--train trains on the train split; tune and report on two other splits")
    if not (train or simulated) and dataroot is None and eval_split == "train":
        # The bundled weights' training scenes are known up front: the synthetic world's train split.
        raise LT3DError(
            "--eval-split train: the bundled detectors were trained on the synthetic world's train "
            "scenes, so they cannot be scored there; report on val or test"
        )
    if train:
        typer.echo(
            "--train: training CenterPoint, FCOS3D and CenterNet2-lite (tiny presets) first, about 30 minutes "
            "on 2 cores",
            err=True,
        )
    # A demo that fails or is interrupted leaves no half-written folder to block its re-run.
    with removed_on_failure(output):
        start = time.time()
        cfg = load_config("nuscenes-lt3d")
        # world, GT, 6 detections (1 when simulated), sweep, fuse, calibrate, 7 evaluations, eval2d (not when
        # simulated), render; --train adds 3 trainings.
        with stage_progress("demo", total=20 - 6 * int(simulated) + 3 * int(train)) as say:
            if dataroot is not None:
                world = dataroot
                say(f"using the dataset at {dataroot}")
            else:
                world = cached_world(
                    demo_world_config(
                        scenes, samples_per_scene, test_samples_per_scene, test_tail_boost, seed, workers
                    ),
                    say,
                )
            say("exporting ground truth")
            ds, splits = _export_splits(world, output, (tune_split, eval_split))
            if simulated:
                say("simulating detectors")
                detections = _simulate_detectors(splits, output, seed)
                names = {"lidar": "LiDAR (simulated)", "rgb": "RGB (simulated monocular 3D)"}
                what = "simulated detectors"
            else:
                checkpoints = (
                    _train_detectors(world, output, workers, say) if train else dict.fromkeys(DETECTORS, "synth-tiny")
                )
                detections = _trained_detections(world, output, checkpoints, workers, say, (tune_split, eval_split))
                names = {"lidar": "CenterPoint (LiDAR)", "rgb": "FCOS3D (RGB)"}
                what = f"{'freshly trained' if train else 'bundled synth-tiny'} tiny detectors"
            say(f"sweeping the filter radius on {tune_split}")
            base = Filter.from_preset("nuscenes-lt3d")
            tune_gt = splits[tune_split]
            tune_lidar, tune_rgb, _ = detections[tune_split]
            sweep = sweep_radii(
                tune_lidar,
                tune_rgb,
                tune_gt,
                cfg=cfg,
                radii=list(SWEEP_RADII_M),
                base=base,
                workers=workers,
                title=f"{names['lidar']} filtered by {names['rgb']}, {tune_split}",
            )
            write_text(output / "sweep" / "sweep.csv", sweep.csv())
            sweep.plot(output / "sweep" / "sweep_map")
            best = sweep.best_radius_m or base.radius_m
            say(f"fusing {eval_split} (filter at {best:g} m, then rescore)")
            val = splits[eval_split]
            lidar, rgb, boxes2d = detections[eval_split]
            filtered = replace(base, radius_m=best)(lidar, Evidence(rgb=rgb)).table
            val_2d = Evidence(boxes2d=boxes2d, cameras=val.cameras)
            fused = Rescore()(filtered, val_2d).table
            write_parquet(filtered, output / "detections" / f"lidar_filtered_{eval_split}.parquet")
            write_parquet(fused, output / "detections" / f"lidar_filtered_rescored_{eval_split}.parquet")
            say(f"calibrating late fusion on {tune_split} (coordinate search), fusing {eval_split}")
            late = LateFusion.from_preset("lt3d-lf")
            calibration = fit_coordinate(
                late,
                detections[tune_split][0],
                Evidence(boxes2d=detections[tune_split][2], cameras=tune_gt.cameras),
                tune_gt,
            )
            write_text(output / "latefusion_calibration.json", json.dumps(calibration.to_json(), indent=1))
            late_stage = replace(late, calibration=calibration)
            late_fused = late_stage(lidar, val_2d).table
            filtered_late = late_stage(filtered, val_2d).table
            rescored = Rescore()(lidar, val_2d).table
            write_parquet(late_fused, output / "detections" / f"lidar_latefusion_{eval_split}.parquet")
            write_parquet(filtered_late, output / "detections" / f"lidar_filtered_latefusion_{eval_split}.parquet")
            lf = f"late fusion (calibrated on {tune_split})"
            runs = {
                names["rgb"]: ("rgb", rgb),
                names["lidar"]: ("lidar", lidar),
                f"{names['lidar']} + filter {best:g} m": ("lidar_filter", filtered),
                f"{names['lidar']} + rescore": ("lidar_rescore", rescored),
                f"{names['lidar']} + filter {best:g} m + rescore": ("lidar_filter_rescore", fused),
                f"{names['lidar']} + {lf}": ("lidar_latefusion", late_fused),
                f"{names['lidar']} + filter {best:g} m + {lf}": ("lidar_filter_latefusion", filtered_late),
            }
            results, overlap, reports = {}, {}, {}
            for name, (slug, table) in runs.items():
                say(f"evaluating {name}")
                report = evaluate(
                    val.table("gt"),
                    table,
                    cfg,
                    frames=val.frames,
                    bike_racks=val.bike_racks,
                    bootstrap=bootstrap,
                    seed=seed,
                )
                report.write(output / "eval" / slug)
                results[name] = report.summary
                reports[name] = report
                overlap[name] = report.summary["lt3d"]["training_overlap"]
                # The summary plots of every evaluation; per-class curves (36 figures each) are what
                # `lt3d-fuse eval` on a table of demo-out/detections writes.
                write_plots(report, cfg, output / "eval" / slug / "plots", per_class=False)
            summary2d = None
            if not simulated:
                from lt3d.eval.image.evaluate import evaluate_2d

                say("evaluating CenterNet2-lite (2D, COCO AP)")
                report2d = evaluate_2d(val, boxes2d, cfg.taxonomy)
                report2d.write(output / "eval" / "centernet2_2d")
                summary2d = report2d.summary
            say("rendering a sample")
            samples = list(val.table("frames").col("sample_token"))
            render_sample(
                ds,
                samples[len(samples) // 2],
                output / "sample.png",
                gt=val.gt,
                preds=[("fused", fused)],
                score_min=0.4,
            )
        gains = _paired_gains(reports, names["lidar"]) if bootstrap else {}
        _print_results(results, gains, len(samples), what, eval_split)
        summary = {
            name: {
                "groups": s["lt3d"]["groups"],
                "nd_score": s["nd_score"],
                **(
                    {"bootstrap": {k: s["bootstrap"][k] for k in ("groups", "mean_ap", "nd_score")}}
                    if "bootstrap" in s
                    else {}
                ),
            }
            for name, s in results.items()
        }
        if summary2d is not None:
            groups = "  ".join(f"{g} {100 * v['ap50']:.1f}" for g, v in summary2d["groups"].items())
            typer.echo(f"CenterNet2-lite 2D AP@0.5 % on {eval_split}: {groups}")
            summary["CenterNet2-lite (2D)"] = {"groups2d": summary2d["groups"]}
        first = next(iter(results.values()))
        write_text(
            output / "demo_summary.json",
            json.dumps(
                json_safe(
                    {
                        "world": str(world),
                        "detectors": what,
                        "tune_split": tune_split,
                        "eval_split": eval_split,
                        "results": summary,
                        "paired_gains": gains,
                        "num_gt": first["lt3d"]["num_gt"],
                        "num_objects": first["lt3d"]["num_objects"],
                        "bootstrap": {
                            k: v
                            for k, v in first["bootstrap"].items()
                            if k in ("replicates", "unit", "level", "seed", "num_scenes", "notes")
                        }
                        if "bootstrap" in first
                        else None,
                        "training_overlap": overlap,
                    }
                ),
                indent=1,
            ),
        )
        typer.echo(
            f"filter radius chosen on {tune_split} by the sweep: {best:g} m; world {world}; outputs in {output} "
            f"({time.time() - start:.0f} s)"
        )

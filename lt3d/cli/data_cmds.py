"""``synth``, ``gt`` and ``render``: the dataset commands."""

import time
from pathlib import Path
from typing import Annotated

import typer

from lt3d.cli.app import app
from lt3d.cli.shared_options import OverwriteOpt
from lt3d.data.nuscenes_version import resolve_version  # noqa: F401  (re-exported)
from lt3d.errors import LT3DError


@app.command("synth")
def synth_command(
    output: Annotated[Path, typer.Option("-o", "--output", help="Dataset root to write (nuScenes layout).")],
    *,
    scenes: Annotated[
        int | None,
        typer.Option(help="Scenes (default 10, or the sum of --splits; <= 10 is mini size, version v1.0-mini)."),
    ] = None,
    splits: Annotated[
        str | None, typer.Option(help="Scene counts TRAIN,VAL,TEST, e.g. 32,8,8 (default: from the fractions).")
    ] = None,
    val_fraction: Annotated[float, typer.Option(help="Share of scenes in val when --splits is not given.")] = 0.2,
    test_fraction: Annotated[float, typer.Option(help="Share of scenes in test when --splits is not given.")] = 0.2,
    samples_per_scene: Annotated[int, typer.Option(help="Keyframes (2 Hz) per scene.")] = 20,
    seed: Annotated[int, typer.Option(help="Random seed; output is deterministic given it.")] = 0,
    sweeps: Annotated[int, typer.Option(help="LiDAR sweeps written per keyframe (keyframe + previous).")] = 10,
    image_scale: Annotated[float, typer.Option(help="Camera image size factor (1 = 1600x900).")] = 1.0,
    beams: Annotated[int, typer.Option(help="LiDAR beams (difficulty knob).")] = 32,
    range_noise: Annotated[float, typer.Option(help="LiDAR range noise sigma, m.")] = 0.02,
    appearance_similarity: Annotated[float, typer.Option(help="0: sibling classes look distinct; 1: identical.")] = 0.0,
    clutter: Annotated[int, typer.Option(help="Unannotated background objects per scene.")] = 20,
    tail_boost: Annotated[float, typer.Option(help="Class-frequency exponent (<1 flattens the tail).")] = 1.0,
    test_samples_per_scene: Annotated[
        int | None, typer.Option(help="Keyframes of each test scene [default: --samples-per-scene].")
    ] = None,
    test_tail_boost: Annotated[
        float | None, typer.Option(help="Class-frequency exponent of the test scenes [default: --tail-boost].")
    ] = None,
    workers: Annotated[int, typer.Option(help="Processes generating scenes.")] = 2,
    tables_only: Annotated[
        bool,
        typer.Option(
            "--tables-only", help="Write the nuScenes tables only, no sensor files (trainval-scale benchmarks)."
        ),
    ] = False,
) -> None:
    """Generate the synthetic long-tailed world as a nuScenes-format dataset."""
    from lt3d.cli.progress import count_progress
    from lt3d.data.synth import SynthConfig, generate

    if output.exists() and any(output.iterdir()):
        raise LT3DError(f"{output}: exists and is not empty; choose a new folder")
    import math

    from lt3d.options import check_seeds

    check_seeds({"--seed": seed})

    split_sizes: tuple[int, int, int] | None = None
    if splits is not None:
        try:
            sizes = tuple(int(v) for v in splits.split(","))
        except ValueError:
            sizes = ()
        if len(sizes) != 3 or min(sizes) < 0 or sizes[0] < 1:
            raise LT3DError(f"synth: --splits {splits!r}: three scene counts TRAIN,VAL,TEST (>= 0, train >= 1)")
        split_sizes = (sizes[0], sizes[1], sizes[2])
        if scenes is not None and scenes != sum(split_sizes):
            raise LT3DError(f"synth: --splits {splits} sums to {sum(split_sizes)} scenes, not --scenes {scenes}")
        scenes = sum(split_sizes)
    scenes = 10 if scenes is None else scenes
    checks = {
        "--scenes": scenes >= 1,
        "--val-fraction": math.isfinite(val_fraction) and 0 <= val_fraction < 1,
        "--test-fraction": math.isfinite(test_fraction) and 0 <= test_fraction < 1,
        "--samples-per-scene": samples_per_scene >= 1,
        "--sweeps": sweeps >= 1,
        "--image-scale": math.isfinite(image_scale) and image_scale > 0,
        "--beams": beams >= 2,
        "--range-noise": math.isfinite(range_noise) and range_noise >= 0,
        "--appearance-similarity": math.isfinite(appearance_similarity) and 0 <= appearance_similarity <= 1,
        "--clutter": clutter >= 0,
        "--tail-boost": math.isfinite(tail_boost) and tail_boost > 0,
        "--test-samples-per-scene": test_samples_per_scene is None or test_samples_per_scene >= 1,
        "--test-tail-boost": test_tail_boost is None or (math.isfinite(test_tail_boost) and test_tail_boost > 0),
        "--workers": workers >= 0,
    }
    bad = [k for k, ok in checks.items() if not ok]
    if bad:
        raise LT3DError(
            f"synth: invalid {', '.join(bad)} (scenes, samples-per-scene, sweeps >= 1; workers >= 0; beams >= 2; "
            "image-scale, tail-boost, test-tail-boost > 0; test-samples-per-scene >= 1; range-noise, clutter >= 0; "
            "appearance-similarity in [0, 1]; "
            "val/test fractions in [0, 1); "
            "no NaN)"
        )
    cfg = SynthConfig(
        scenes=scenes,
        samples_per_scene=samples_per_scene,
        seed=seed,
        sweeps=sweeps,
        image_scale=image_scale,
        beams=beams,
        range_noise_m=range_noise,
        appearance_similarity=appearance_similarity,
        clutter=clutter,
        tail_boost=tail_boost,
        workers=workers,
        tables_only=tables_only,
        val_fraction=val_fraction,
        test_fraction=test_fraction,
        splits=split_sizes,
        test_samples_per_scene=test_samples_per_scene,
        test_tail_boost=test_tail_boost,
    )
    from lt3d.data.synth.writer import scene_names

    scene_names(cfg)  # a split that cannot be named fails before any folder is made
    start = time.time()
    from lt3d.files import atomic_output_dir

    with count_progress("synth: scenes", scenes) as update, atomic_output_dir(output) as tmp:
        summary = generate(tmp, cfg, progress=lambda done, total: update(done))
        summary["dataroot"] = str(output)
    elapsed = time.time() - start
    typer.echo(
        f"wrote {summary['version']} at {output}: {summary['scenes']} scenes "
        f"({summary['train_scenes']} train / {summary['val_scenes']} val / {summary['test_scenes']} test), "
        f"{summary['samples']} samples, "
        f"{summary['annotations']} annotations in {elapsed:.1f} s ({summary['samples'] / elapsed:.1f} samples/s)"
    )


@app.command("gt")
def gt_command(
    output: Annotated[Path, typer.Option("-o", "--output", help="GT_DIR to write.")],
    *,
    dataroot: Annotated[Path | None, typer.Option(help="nuScenes-format dataset root.")] = None,
    version: Annotated[
        str | None, typer.Option(help="e.g. v1.0-trainval, v1.0-mini (default: the one present).")
    ] = None,
    split: Annotated[
        str | None,
        typer.Option(
            help="train, val, test, mini_train, mini_val, all, or a scene-list file (default val; not with --infos)."
        ),
    ] = None,
    taxonomy: Annotated[
        str | None, typer.Option(help="Taxonomy of the exported labels (--dataroot only; default nuscenes-lt3d).")
    ] = None,
    av2_root: Annotated[Path | None, typer.Option(help="AV2 sensor-dataset root (instead of --dataroot).")] = None,
    infos: Annotated[
        Path | None,
        typer.Option(
            help="mmdet3d nuScenes infos (.pkl as create_data.py writes it, or JSON; 10 classes) instead of --dataroot."
        ),
    ] = None,
    derive_groups: Annotated[
        Path | None,
        typer.Option(
            help="Also write a taxonomy JSON whose Many/Medium/Few groups come from this split's GT box counts (LT3D's "
            "thresholds: > 50k Many, < 5k Few); --taxonomy takes it (for AV2, which has no published split; "
            "derive it on train)."
        ),
    ] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Export ground truth, frames, cameras, bike racks and the 2D GT (when cameras are known) to
    GT_DIR for eval, eval2d and fusion.
    """
    from lt3d.data.datasets import DatasetSplit, export_gt

    dataset = DatasetSplit(dataroot=dataroot, version=version, split=split or "val", infos=infos, av2_root=av2_root)
    source = {"infos": "--infos", "av2": "--av2-root"}.get(dataset.kind)
    if source and taxonomy is not None:
        # Their labels come with the file (the infos' 10 classes, AV2's categories): a taxonomy
        # cannot be chosen, and a silently ignored option would mislead.
        raise LT3DError(
            f"gt: --taxonomy applies to --dataroot only; {source} exports its own labels "
            f"({'nuscenes' if infos is not None else 'av2'} taxonomy)"
        )
    if infos is not None and split is not None:
        raise LT3DError("gt: an infos file is one split already; --split applies to --dataroot and --av2-root")
    if derive_groups is not None:
        from lt3d.files import check_file_output

        if derive_groups.suffix.lower() != ".json":
            raise LT3DError(f"--derive-groups {derive_groups}: a taxonomy is written as .json")
        check_file_output(derive_groups, [], overwrite)
    start = time.time()
    from lt3d.cli.progress import stage_progress

    with stage_progress("gt", total=3) as say:
        gt_dir, written = export_gt(output, dataset, taxonomy=taxonomy or "nuscenes-lt3d", progress=say)
    dropped = getattr(gt_dir, "dropped_unlabelled", 0)  # an mmdet3d infos file's tables count them
    if dropped:
        typer.echo(f"note: {dropped} box(es) outside the 10 detection classes were dropped")
    if derive_groups is not None:
        import json

        import numpy as np

        from lt3d.files import write_text
        from lt3d.taxonomy import with_derived_groups

        gt_table = gt_dir.table("gt")
        labels, counts = np.unique(np.asarray(gt_table.col("label")).astype(str), return_counts=True)
        spec = with_derived_groups(
            str(gt_table.taxonomy), dict(zip(labels.tolist(), counts.tolist())), f"the {dataset.split} split's GT boxes"
        )
        write_text(derive_groups, json.dumps(spec, indent=1))
        typer.echo(
            f"wrote {derive_groups}: "
            + "; ".join(f"{g} {len(m)}" for g, m in spec["groups"].items())
            + " classes (use it with --taxonomy)"
        )
    elapsed = time.time() - start
    n = len(gt_dir.table("frames"))
    typer.echo(
        f"wrote {', '.join(p.name for p in written)} to {output}: {n} samples, {len(gt_dir.table('gt'))} GT boxes "
        f"in {elapsed:.1f} s ({n / elapsed:.0f} samples/s)"
    )


@app.command("render")
def render_command(
    sample: Annotated[str, typer.Option(help="Sample token (AV2: {log_id}:{timestamp_ns}).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.")],
    *,
    dataroot: Annotated[Path | None, typer.Option(help="nuScenes-format dataset root.")] = None,
    infos: Annotated[Path | None, typer.Option(help="mmdet3d infos (.pkl or JSON) instead of --dataroot.")] = None,
    av2_root: Annotated[Path | None, typer.Option(help="AV2 sensor-dataset root instead of --dataroot.")] = None,
    split: Annotated[str, typer.Option(help="AV2 split folder (with --av2-root).")] = "val",
    version: Annotated[str | None, typer.Option(help="Dataset version (default: the one present).")] = None,
    gt: Annotated[Path | None, typer.Option(help="GT_DIR whose gt.parquet to draw.")] = None,
    pred: Annotated[list[Path] | None, typer.Option("--pred", help="Prediction tables to draw (repeatable).")] = None,
    score_min: Annotated[float, typer.Option(help="Hide predictions below this score.")] = 0.3,
    sweeps: Annotated[int, typer.Option(help="LiDAR sweeps to aggregate (nuScenes format).")] = 1,
    overwrite: OverwriteOpt = False,
) -> None:
    """Bird's-eye view of a sample's LiDAR with GT/predicted boxes, and its cameras with boxes:
    nuScenes-format dataroots, mmdet3d infos and AV2 logs.
    """
    from lt3d.convert.formats import read_boxes3d
    from lt3d.data.datasets import dataset_kind
    from lt3d.data.render import render_sample, view_from_av2, view_from_infos, view_from_nuscenes
    from lt3d.tables.gt_dir import read_gt_dir

    dataset_kind(dataroot, infos, av2_root)
    from lt3d.files import check_file_output

    if output.suffix.lower() != ".png":
        raise LT3DError(f"{output}: render writes a PNG; give a file path ending in .png")
    check_file_output(output, [p for p in (gt, *(pred or [])) if p is not None], overwrite)
    if not score_min == score_min:
        raise LT3DError("invalid --score-min: nan")
    if sweeps < 1:
        raise LT3DError(f"invalid --sweeps: {sweeps} (>= 1)")
    if dataroot is not None:
        from lt3d.data.nuscenes import NuScenesDataset

        view = view_from_nuscenes(NuScenesDataset(dataroot, resolve_version(dataroot, version)), sample, sweeps)
    elif infos is not None:
        view = view_from_infos(infos, sample)
    else:
        assert av2_root is not None  # dataset_kind: exactly one of the three roots is given
        view = view_from_av2(av2_root, split, sample)
    gt_table = read_gt_dir(gt).gt if gt else None
    preds = [(p.stem, read_boxes3d(p)) for p in pred or []]
    written = render_sample(view, sample, output, gt=gt_table, preds=preds, score_min=score_min)
    typer.echo(f"wrote {written}")

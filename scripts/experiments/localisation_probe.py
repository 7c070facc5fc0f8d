"""Where a 2D detector's AP@0.5 is lost: AP per class at IoU 0.1 / 0.3 / 0.5 / 0.7, the
class-agnostic AP (localisation and recall without classification) and each class's recall
ceiling at IoU 0.5 (the share of its GT boxes any kept prediction of the class matches).

Usage:
    python scripts/experiments/localisation_probe.py --gt GT_DIR --pred boxes2d.parquet [--group Many]

It reuses eval2d's matching and accumulation (COCO rules, 100 detections per image and class)
at other IoU thresholds; AP@0.5 equals eval2d's.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from lt3d.eval.image.accumulate import precision_table
from lt3d.eval.image.inputs import prepare_image_inputs
from lt3d.eval.image.matching import match_images
from lt3d.tables.gt_dir import read_gt_dir
from lt3d.tables.io import read_parquet
from lt3d.tables.schema import TableKind
from lt3d.taxonomy import load_taxonomy

THRESHOLDS = np.array([0.1, 0.3, 0.5, 0.7])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gt", required=True, help="a GT folder with gt2d.parquet and cameras.parquet (lt3d-fuse gt)")
    parser.add_argument("--pred", required=True, help="a Boxes2D table")
    parser.add_argument("--group", default="Many", help="the taxonomy group whose classes are listed")
    parser.add_argument("--taxonomy", default="nuscenes-lt3d")
    args = parser.parse_args()
    gt_dir, pred = read_gt_dir(args.gt), read_parquet(args.pred, TableKind.BOXES2D)
    taxonomy = load_taxonomy(args.taxonomy)
    classes = tuple(taxonomy.classes)
    inputs = prepare_image_inputs(gt_dir.gt2d, pred, gt_dir.cameras, classes, taxonomy)
    match = match_images(inputs.pred, inputs.gt, len(inputs.images), len(classes), THRESHOLDS)
    precision = precision_table(match, inputs.gt, len(classes))
    at = THRESHOLDS.tolist().index(0.5)
    print("class           " + "  ".join(f"AP@{t:.1f}" for t in THRESHOLDS) + "  recall ceiling@0.5  GT")
    for name in taxonomy.groups[args.group]:
        k = classes.index(name)
        n_gt = int((inputs.gt.label == k).sum())
        if not n_gt:
            print(f"{name:15s} (no GT)")
            continue
        kept = (inputs.pred.label == k) & match.kept
        ceiling = match.matched[at, kept].sum() / n_gt
        print(
            f"{name:15s} "
            + "  ".join(f"{precision[i, :, k].mean():6.3f}" for i in range(len(THRESHOLDS)))
            + f"  {ceiling:18.3f}  {n_gt}"
        )
    # Every box one class: what is left is localisation and recall.
    agnostic_pred = replace(inputs.pred, label=np.zeros_like(inputs.pred.label))
    agnostic_gt = replace(inputs.gt, label=np.zeros_like(inputs.gt.label))
    agnostic = precision_table(
        match_images(agnostic_pred, agnostic_gt, len(inputs.images), 1, THRESHOLDS), agnostic_gt, 1
    )
    print(f"{'class-agnostic':15s} " + "  ".join(f"{agnostic[i, :, 0].mean():6.3f}" for i in range(len(THRESHOLDS))))


if __name__ == "__main__":
    main()

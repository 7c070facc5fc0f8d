"""``evaluate_2d``: a GT_DIR's 2D ground truth and a Boxes2D prediction table in, an ``Eval2DReport`` out."""

from __future__ import annotations

from lt3d.errors import LT3DError
from lt3d.eval.image.inputs import check_prediction_samples, prepare_image_inputs
from lt3d.eval.image.matching import IOU_THRESHOLDS, MAX_DETS, match_images
from lt3d.eval.image.summary import Eval2DReport, build_report
from lt3d.tables.gt_dir import GT2D_FILE, GTDir
from lt3d.tables.provenance import check_training_overlap
from lt3d.tables.table import Table
from lt3d.taxonomy import Taxonomy


def evaluate_2d(
    gt_dir: GTDir,
    pred: Table,
    taxonomy: Taxonomy,
    max_dets: int = MAX_DETS,
    *,
    allow_train_overlap: bool = False,
    allow_missing_samples: bool = False,
) -> Eval2DReport:
    """COCO AP (IoU 0.50:0.05:0.95, 101 recall points, ``max_dets`` per image and class) per class,
    Many/Medium/Few/All group and camera, over the images of ``gt_dir.cameras``.

    Raises ``LT3DError`` when the GT_DIR has no cameras or no 2D GT, for bad predictions
    (``prepare_image_inputs``), and when the detector behind ``pred`` trained on any evaluated
    sample (its provenance's training record) unless ``allow_train_overlap``; the summary's
    ``training_overlap`` lists what was checked and what overlapped. GT samples the predictions
    do not cover are refused unless ``allow_missing_samples`` (then scored as empty; the count is
    the summary's ``missing_samples``).
    """
    if gt_dir.cameras is None or not len(gt_dir.cameras):
        raise LT3DError("the GT folder has no cameras.parquet: 2D evaluation needs the images")
    if gt_dir.gt2d is None:
        raise LT3DError(
            f"the GT folder has no {GT2D_FILE}: write it with `lt3d-fuse gt` (it does when cameras are known)"
        )
    overlap = check_training_overlap(pred, gt_dir.cameras.sample_list(), allow=allow_train_overlap, command="eval2d")
    missing = check_prediction_samples(pred, gt_dir.cameras.sample_list(), allow_missing_samples)
    inputs = prepare_image_inputs(gt_dir.gt2d, pred, gt_dir.cameras, tuple(taxonomy.classes), taxonomy)
    match = match_images(inputs.pred, inputs.gt, len(inputs.images), len(inputs.classes), IOU_THRESHOLDS, max_dets)
    report = build_report(inputs, match, taxonomy.groups)
    report.summary["training_overlap"] = overlap
    report.summary["missing_samples"] = missing
    return report

"""Precision at COCO's 101 recall points, per class and IoU threshold (``COCOeval.accumulate``).

For each class: its kept detections over all images in descending score (ties: image order, then
the within-image order), cumulative TP/FP counts, recall = TP / #GT, precision = TP / (TP + FP +
eps), the precision envelope (monotone from the right), sampled at the first detection whose
recall reaches each recall point (0 beyond the highest recall). A class without GT gets -1, as in
pycocotools, and is left out of the means.
"""

from __future__ import annotations

import numpy as np

from lt3d.eval.image.inputs import ImageBoxes
from lt3d.eval.image.matching import MatchResult

RECALL_POINTS = np.linspace(0.0, 1.00, int(np.round((1.00 - 0.0) / 0.01)) + 1, endpoint=True)


def precision_table(
    match: MatchResult, gt: ImageBoxes, num_classes: int, image_mask: np.ndarray | None = None
) -> np.ndarray:
    """(T, R, K) precision at the recall points; -1 for classes without GT.

    ``image_mask`` (num_images,) restricts both sides to some images (e.g. one camera).
    """
    pred = match.pred
    keep = match.kept.copy()
    gt_label = gt.label
    if image_mask is not None:
        keep &= image_mask[pred.image]
        gt_label = gt.label[image_mask[gt.image]]
    npos = np.bincount(gt_label, minlength=num_classes)
    n_thr = len(match.thresholds)
    out = np.full((n_thr, len(RECALL_POINTS), num_classes), -1.0)
    rows = np.flatnonzero(keep)
    # Descending score; ties by image, then by the rank inside the image (score, then input order).
    rows = rows[np.lexsort((pred.order[rows], pred.image[rows], -pred.score[rows], pred.label[rows]))]
    bounds = np.searchsorted(pred.label[rows], np.arange(num_classes + 1))
    for k in np.flatnonzero(npos):
        sel = rows[bounds[k] : bounds[k + 1]]
        tp = np.cumsum(match.matched[:, sel], axis=1).astype(float)
        fp = np.cumsum(~match.matched[:, sel], axis=1).astype(float)
        q = np.zeros((n_thr, len(RECALL_POINTS)))
        nd = len(sel)
        if nd:
            recall = tp / npos[k]
            precision = tp / (fp + tp + np.spacing(1))
            envelope = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
            for t in range(n_thr):
                idx = np.searchsorted(recall[t], RECALL_POINTS, side="left")
                ok = idx < nd
                q[t, ok] = envelope[t, idx[ok]]
        out[:, :, k] = q
    return out

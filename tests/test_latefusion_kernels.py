"""The late-fusion matcher's per-camera gain kernel against a numpy reference written here
(IoU, IoA of the 2D box and the 2D centre inside the projected box, as whole matrices, then each
match mode's rule) on random boxes with touching edges, zero-area boxes, nested boxes and ties.
"""

import numpy as np
import pytest

from lt3d.fusion.latefusion import MATCH_MODES, MIN_MATCH_SCORE
from lt3d.fusion.latefusion_kernels import camera_gain_kernel


def reference_gain(proj, det, compat, mode, thr, relaxed_iou, min_ioa, centre_score):
    """(P,D) gains as whole-matrix numpy: <= 0 is no match."""
    x1 = np.maximum(proj[:, None, 0], det[None, :, 0])
    y1 = np.maximum(proj[:, None, 1], det[None, :, 1])
    x2 = np.minimum(proj[:, None, 2], det[None, :, 2])
    y2 = np.minimum(proj[:, None, 3], det[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_p = np.clip(proj[:, 2] - proj[:, 0], 0, None) * np.clip(proj[:, 3] - proj[:, 1], 0, None)
    area_d = np.clip(det[:, 2] - det[:, 0], 0, None) * np.clip(det[:, 3] - det[:, 1], 0, None)
    union = area_p[:, None] + area_d[None, :] - inter
    iou = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    if mode != "class_relaxed":
        ok = (iou > thr) & (compat if mode == "class_iou" else True)
        return np.where(ok, iou - thr, 0.0)
    ioa = np.divide(inter, np.broadcast_to(area_d, inter.shape), out=np.zeros_like(inter), where=area_d[None, :] > 0)
    cx, cy = (det[:, 0] + det[:, 2]) / 2, (det[:, 1] + det[:, 3]) / 2
    inside = (cx >= proj[:, None, 0]) & (cx <= proj[:, None, 2]) & (cy >= proj[:, None, 1]) & (cy <= proj[:, None, 3])
    if centre_score is None:
        inside = np.zeros_like(inside)
    valid = compat & ((iou >= relaxed_iou) | (ioa >= min_ioa) | inside)
    score = np.maximum(np.maximum(iou, ioa), np.where(inside, centre_score or 0.0, 0.0))
    return np.where(valid, score - MIN_MATCH_SCORE, 0.0)


def boxes(rng, n):
    """Boxes on a coarse grid (shared edges, ties), some of zero width or height."""
    a = rng.integers(0, 6, size=(n, 2)) * 10.0
    size = rng.integers(0, 5, size=(n, 2)) * 10.0
    return np.concatenate([a, a + size], axis=1)


def near_copies(rng, proj, n):
    """2D boxes that mostly overlap the projected ones: shifted, shrunk or grown copies (nested and
    touching boxes, IoU and IoA on both sides of the thresholds), and a few unrelated boxes.
    """
    if not len(proj):
        return boxes(rng, n)
    base = proj[rng.integers(0, len(proj), n)]
    shift = rng.integers(-1, 2, size=(n, 2)) * 5.0
    grow = rng.integers(-1, 2, size=(n, 2)) * 5.0
    out = np.concatenate([base[:, :2] + shift - grow, base[:, 2:] + shift + grow], axis=1)
    unrelated = rng.random(n) < 0.2
    out[unrelated] = boxes(rng, int(unrelated.sum()))
    return out


@pytest.mark.parametrize("mode", MATCH_MODES)
@pytest.mark.parametrize("centre_score", [None, 0.51])
@pytest.mark.parametrize("seed", range(12))
def test_the_kernel_gives_the_reference_gains_compacted(mode, centre_score, seed):
    rng = np.random.default_rng(seed)
    n_p, n_d, n_classes = int(rng.integers(0, 12)), int(rng.integers(0, 12)), 3
    proj = boxes(rng, n_p)
    det = near_copies(rng, proj, n_d)
    box_label, det_label = rng.integers(0, n_classes, n_p), rng.integers(0, n_classes, n_d)
    compatible = np.eye(n_classes, dtype=bool)
    compatible[0, 1] = True  # one relaxed pair, in one direction only
    compat = compatible[np.ix_(box_label, det_label)]
    args = (0.5, 0.3, 0.7)
    expected = reference_gain(proj, det, compat, mode, *args, centre_score)
    sub, rows, cols = camera_gain_kernel(
        proj, det, box_label, det_label, compatible, MATCH_MODES.index(mode), *args,
        centre_score is not None, float(centre_score or 0.0), MIN_MATCH_SCORE,
    )  # fmt: skip
    positive = expected > 0
    assert list(rows) == list(np.flatnonzero(positive.any(1))) and list(cols) == list(np.flatnonzero(positive.any(0)))
    assert np.array_equal(sub, np.where(positive, expected, 0.0)[np.ix_(rows, cols)])  # to the last bit

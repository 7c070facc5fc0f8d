"""Detector building blocks against independent references: a Python loop for pillarisation,
shapely for rotated IoU and NMS, hand computations for the coders, heatmaps and losses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely.geometry as sg
import torch
from hypothesis import given
from hypothesis import strategies as st

from lt3d.bev_iou import nms_per_class, rotated_iou_bev
from lt3d.detectors.ops.coders import AnchorResidualCoder, CenterCoder
from lt3d.detectors.ops.heatmap import draw_gaussian, gaussian_radius
from lt3d.detectors.ops.losses import gaussian_focal_loss, sigmoid_focal_loss
from lt3d.detectors.ops.peaks import is_peak, max_3x3
from lt3d.detectors.ops.pillars import PillarGrid, pillarise

GRID = PillarGrid(range_m=(-4.0, -4.0, -2.0, 4.0, 4.0, 2.0), pillar_m=0.5)


def random_points(rng, n):
    pts = np.column_stack(
        [rng.uniform(-5, 5, (n, 2)), rng.uniform(-3, 3, n), rng.uniform(0, 255, n), rng.uniform(0, 0.5, n)]
    ).astype(np.float32)
    return pts


def test_pillarise_equals_a_python_loop():
    rng = np.random.default_rng(0)
    pts = random_points(rng, 3000)
    batch = rng.integers(0, 3, len(pts))
    p = pillarise(torch.from_numpy(pts), torch.from_numpy(batch), 3, GRID)
    # Reference: walk the points one by one.
    cells: dict[tuple, list[int]] = {}
    kept = []
    for i, (x, y, z, *_rest) in enumerate(pts):
        if not (-4 <= x < 4 and -4 <= y < 4 and -2 <= z < 2):
            continue
        ix, iy = int(math.floor((x + 4) / 0.5)), int(math.floor((y + 4) / 0.5))
        cells.setdefault((int(batch[i]), iy, ix), []).append(i)
        kept.append((i, int(batch[i]) * 256 + iy * 16 + ix, (ix + 0.5) * 0.5 - 4, (iy + 0.5) * 0.5 - 4))
    assert len(p.points) == len(kept)
    np.testing.assert_array_equal(p.points.numpy(), pts[[k[0] for k in kept]])
    np.testing.assert_array_equal(p.cell.numpy(), [k[1] for k in kept])
    np.testing.assert_allclose(p.center_xy.numpy(), [(k[2], k[3]) for k in kept], atol=1e-6)
    count = np.zeros(3 * 256)
    for (b, iy, ix), members in cells.items():
        count[b * 256 + iy * 16 + ix] = len(members)
    np.testing.assert_array_equal(p.count.numpy(), count)
    for row, (_, cell, _, _) in enumerate(kept):
        b, iy, ix = cell // 256, (cell % 256) // 16, cell % 16
        np.testing.assert_allclose(p.mean_xyz[row].numpy(), pts[cells[(b, iy, ix)], :3].mean(axis=0), atol=1e-5)


def test_pillar_encoder_max_pools_each_pillar():
    from lt3d.detectors.models.backbone import PillarEncoder
    from lt3d.detectors.ops.pillars import pillar_point_features

    torch.manual_seed(0)
    enc = PillarEncoder(GRID, 8).eval()
    rng = np.random.default_rng(1)
    pts = torch.from_numpy(random_points(rng, 500))
    batch = torch.zeros(len(pts), dtype=torch.long)
    bev = enc(pts, batch, 1)  # (1, 8, 16, 16)
    p = pillarise(pts, batch, 1, GRID)
    feats = torch.relu(enc.norm(enc.linear(pillar_point_features(p))))
    expected = torch.zeros(8, 16, 16)
    for row in range(len(p.cell)):
        iy, ix = divmod(int(p.cell[row]), 16)
        expected[:, iy, ix] = torch.maximum(expected[:, iy, ix], feats[row])
    torch.testing.assert_close(bev[0], expected)


@pytest.mark.parametrize("edges", [(), (0.025,)])
def test_pillar_encoder_returns_a_contiguous_nchw_image(edges):
    """The pseudo-image is plain NCHW memory (oracle: the strides of a freshly made contiguous
    tensor), one bin or several: a channels-last view reaches the same values but sends the
    convolutions down other kernels, which changed trainings' bits from the first step.
    """
    from lt3d.detectors.models.backbone import PillarEncoder

    torch.manual_seed(0)
    enc = PillarEncoder(GRID, 8, 10.0, edges).eval()
    rng = np.random.default_rng(3)
    pts = torch.from_numpy(random_points(rng, 300))
    bev = enc(pts, torch.zeros(len(pts), dtype=torch.long), 1)
    assert bev.stride() == torch.empty(bev.shape).stride()


def test_time_bins_pillarise_each_bin_apart_with_shared_weights():
    """With ``time_bin_edges_s`` the pseudo-image is, per bin, exactly the one-bin encoder's image
    of that bin's points alone (oracle: the one-bin encoder run on each subset, same weights),
    stacked bin-major along the channels; lags on an edge go to the later bin.
    """
    from lt3d.detectors.models.backbone import PillarEncoder

    torch.manual_seed(0)
    edges = (0.025, 0.075)
    binned = PillarEncoder(GRID, 8, 10.0, edges).eval()
    single = PillarEncoder(GRID, 8, 10.0).eval()
    single.load_state_dict(binned.state_dict())
    rng = np.random.default_rng(2)
    pts = torch.from_numpy(random_points(rng, 600))
    pts[:, 4] = torch.from_numpy(rng.choice([0.0, 0.025, 0.05, 0.1], len(pts)).astype(np.float32))
    batch = torch.from_numpy(rng.integers(0, 2, len(pts)))
    bev = binned(pts, batch, 2)
    assert bev.shape == (2, 24, 16, 16) and binned.out_channels == 24
    lag = pts[:, 4].numpy()
    members = [lag < 0.025, (lag >= 0.025) & (lag < 0.075), lag >= 0.075]
    for k, keep in enumerate(members):
        keep = torch.from_numpy(keep)
        torch.testing.assert_close(bev[:, 8 * k : 8 * (k + 1)], single(pts[keep], batch[keep], 2))


def shapely_iou(a, b):
    def poly(box):
        x, y, length, w, yaw = box
        c, s = math.cos(yaw), math.sin(yaw)
        corners = [
            (x + c * dx - s * dy, y + s * dx + c * dy)
            for dx, dy in ((length / 2, w / 2), (-length / 2, w / 2), (-length / 2, -w / 2), (length / 2, -w / 2))
        ]
        return sg.Polygon(corners)

    pa, pb = poly(a), poly(b)
    union = pa.union(pb).area
    return pa.intersection(pb).area / union if union > 0 else 0.0


def random_bev(rng, n, spread=4.0):
    return np.column_stack([rng.uniform(-spread, spread, (n, 2)), rng.uniform(0.3, 4, (n, 2)), rng.uniform(-4, 4, n)])


def test_rotated_iou_equals_shapely():
    rng = np.random.default_rng(2)
    a, b = random_bev(rng, 40), random_bev(rng, 30)
    ref = np.array([[shapely_iou(x, y) for y in b] for x in a])
    np.testing.assert_allclose(rotated_iou_bev(a, b), ref, atol=1e-9)
    assert (ref > 0).mean() > 0.2  # the case exercises overlaps, not only disjoint pairs
    same = rotated_iou_bev(a[:3], a[:3])
    np.testing.assert_allclose(np.diag(same), 1.0)


def greedy_nms_shapely(boxes, scores, threshold):
    order = sorted(range(len(boxes)), key=lambda i: (-scores[i], i))
    keep = []
    for i in order:
        if all(shapely_iou(boxes[i], boxes[j]) <= threshold for j in keep):
            keep.append(i)
    return keep


@given(st.integers(0, 10_000), st.integers(1, 25), st.integers(1, 4), st.floats(0.0, 0.7))
def test_nms_is_within_class_and_equals_a_shapely_greedy(seed, n, classes, threshold):
    rng = np.random.default_rng(seed)
    boxes = random_bev(rng, n, spread=2.0)
    scores = rng.choice([0.2, 0.5, 0.9], n) + rng.integers(0, 2, n) * rng.uniform(0, 0.05, n)
    labels = rng.integers(0, classes, n)
    kept_order = nms_per_class(boxes, scores, labels, threshold).tolist()
    kept = set(kept_order)
    expected = set()
    for c in range(classes):
        idx = np.flatnonzero(labels == c)
        expected |= {int(idx[k]) for k in greedy_nms_shapely(boxes[idx], scores[idx], threshold)}
    assert kept == expected
    # Best first; equal scores by label, then index.
    assert kept_order == sorted(expected, key=lambda i: (-scores[i], labels[i], i))
    # Relabelling one class's boxes never changes what another class keeps (no cross-class suppression).
    moved = labels.copy()
    moved[labels == 0] = classes  # class 0 becomes a new class: the others' survivors are unchanged
    kept_moved = set(nms_per_class(boxes, scores, moved, threshold).tolist())
    assert {i for i in kept if labels[i] != 0} == {i for i in kept_moved if labels[i] != 0}


def test_center_coder_round_trip():
    rng = np.random.default_rng(3)
    boxes = np.column_stack(
        [
            rng.uniform(-50, 50, (50, 2)),
            rng.uniform(-3, 1, 50),
            rng.uniform(0.3, 12, (50, 3)),
            rng.uniform(-math.pi, math.pi, 50),
            rng.uniform(-10, 10, (50, 2)),
        ]
    ).astype(np.float32)
    coder = CenterCoder((-51.2, -51.2), 0.8)
    cells = coder.cells(boxes)
    assert ((boxes[:, 0] + 51.2) // 0.8 == cells[:, 0]).all()
    code = coder.encode(boxes, cells)
    assert (code[:, :2] >= 0).all() and (code[:, :2] < 1 + 1e-5).all()
    back = coder.decode(torch.from_numpy(code), torch.from_numpy(cells[:, 0]), torch.from_numpy(cells[:, 1])).numpy()
    np.testing.assert_allclose(back, boxes, rtol=1e-4, atol=1e-4)


def test_anchor_coder_round_trip_with_direction_bins():
    from lt3d.detectors.pointpillars import DIR_OFFSET

    rng = np.random.default_rng(4)
    n = 40
    anchors = np.column_stack(
        [rng.uniform(-50, 50, (n, 3)), rng.uniform(0.4, 12, (n, 3)), rng.choice([0, np.pi / 2], n)]
    )
    boxes = np.column_stack(
        [
            anchors[:, :3] + rng.normal(0, 0.5, (n, 3)),
            anchors[:, 3:6] * rng.uniform(0.7, 1.3, (n, 3)),
            rng.uniform(-math.pi, math.pi, n),
            rng.normal(0, 3, (n, 2)),
        ]
    ).astype(np.float32)
    code = AnchorResidualCoder().encode(boxes, anchors.astype(np.float32))
    back = AnchorResidualCoder().decode(torch.from_numpy(code), torch.from_numpy(anchors.astype(np.float32))).numpy()
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(back[:, 7:], boxes[:, 7:], atol=1e-5)
    # The residual alone fixes yaw up to pi; the direction bin (as the target encodes it) restores it.
    dir_bin = (np.mod(boxes[:, 6] - DIR_OFFSET, 2 * np.pi) >= np.pi).astype(float)
    noisy = back[:, 6] + np.pi * rng.integers(0, 2, n)  # any pi-ambiguous yaw
    restored = np.mod(noisy - DIR_OFFSET, np.pi) + DIR_OFFSET + np.pi * dir_bin
    np.testing.assert_allclose(np.cos(restored - boxes[:, 6]), 1.0, atol=1e-5)


def test_gaussian_radius_and_splat_by_hand():
    # CornerNet case 3 for a 10 x 10 box at overlap 0.7: a = 2.8, b = -28, c = -30 -> r = (b' + sqrt(b'^2 - 4ac)) / 2.
    a3, b3, c3 = 4 * 0.7, -2 * 0.7 * 20, (0.7 - 1) * 100
    r3 = (b3 + math.sqrt(b3**2 - 4 * a3 * c3)) / 2
    b1, c1 = 20, 100 * 0.3 / 1.7
    r1 = (b1 + math.sqrt(b1**2 - 4 * c1)) / 2
    b2, c2 = 40, 0.3 * 100
    r2 = (b2 + math.sqrt(b2**2 - 16 * c2)) / 2
    assert gaussian_radius(np.array([10.0]), np.array([10.0]), 0.7)[0] == pytest.approx(min(r1, r2, r3))
    heat = np.zeros((9, 9), np.float32)
    draw_gaussian(heat, 4, 4, 2)
    sigma = 5 / 6
    assert heat[4, 4] == 1.0 and heat[4, 6] == pytest.approx(math.exp(-4 / (2 * sigma**2)), rel=1e-6)
    assert heat[4, 7] == 0.0 and heat[1, 4] == 0.0  # outside the radius
    draw_gaussian(heat, 0, 0, 2)  # at the border: clipped, never wraps
    assert heat[8, 8] == 0.0 and heat[0, 0] == 1.0


def test_focal_losses_by_hand():
    logits = torch.tensor([0.0, 2.0, -1.0])
    target = torch.tensor([1.0, 0.5, 0.0])
    p = 1 / (1 + np.exp(-np.array([0.0, 2.0, -1.0])))
    expected = (
        -((1 - p[0]) ** 2) * np.log(p[0]) - (1 - 0.5) ** 4 * p[1] ** 2 * np.log(1 - p[1]) - p[2] ** 2 * np.log(1 - p[2])
    )
    assert float(gaussian_focal_loss(logits, target)) == pytest.approx(expected, rel=1e-5)
    t = torch.tensor([1.0, 0.0, 0.0])
    pt = np.array([p[0], 1 - p[1], 1 - p[2]])
    alpha = np.array([0.25, 0.75, 0.75])
    expected = (-alpha * (1 - pt) ** 2 * np.log(pt)).sum()
    assert float(sigmoid_focal_loss(logits, t)) == pytest.approx(expected, rel=1e-5)
    assert float(sigmoid_focal_loss(logits, t, weight=torch.tensor([1.0, 0.0, 0.0]))) == pytest.approx(
        -0.25 * (1 - p[0]) ** 2 * np.log(p[0]), rel=1e-5
    )


def _dense_anchor_assignment(anchors, anchor_class, pos_iou, neg_iou, class_coarse, boxes, labels):
    """Brute force of PointPillars' assignment: for every class and output column, the full
    (class-c anchors x column GT) IoU matrix of yaw-snapped rectangles, argmax rules as SECOND's.
    """

    def rects(b):  # (N,5) x, y, l, w, yaw -> x0, y0, x1, y1 with the yaw snapped to an axis
        out = np.zeros((len(b), 4))
        for i, (x, y, length, width, yaw) in enumerate(np.asarray(b, dtype=np.float64)):
            folded = abs((yaw + math.pi / 2) % math.pi - math.pi / 2)
            dx, dy = (width, length) if folded > math.pi / 4 else (length, width)
            out[i] = (x - dx / 2, y - dy / 2, x + dx / 2, y + dy / 2)
        return out

    ra, rb = rects(anchors[:, [0, 1, 3, 4, 6]]), rects(boxes[:, [0, 1, 3, 4, 6]])
    columns = 1 if class_coarse is None else 3
    label = np.zeros((len(anchors), columns), dtype=np.int64)
    matched = np.full(len(anchors), -1)
    for c in range(len(pos_iou)):
        ids = np.flatnonzero(anchor_class == c)
        groups = [labels == c]
        if columns == 3:
            groups += [class_coarse[labels] == class_coarse[c], np.ones(len(labels), bool)]
        for col, members in enumerate(groups):
            gts = np.flatnonzero(members)
            if not len(gts):
                continue
            a, b = ra[ids][:, None], rb[gts][None]
            w = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
            h = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
            area = lambda r: (r[..., 2] - r[..., 0]) * (r[..., 3] - r[..., 1])  # noqa: E731
            iou = w * h / np.maximum(area(a) + area(b) - w * h, 1e-12)
            best = iou.max(axis=1)
            pos = best >= pos_iou[c]
            pos[iou.argmax(axis=0)[iou.max(axis=0) > 0]] = True
            ignore = (best >= neg_iou[c]) & ~pos
            label[ids[ignore], col], label[ids[pos], col] = -1, 1
            if col == 0:
                matched[ids[pos]] = gts[iou.argmax(axis=1)[pos]]
    return label, matched


@pytest.mark.parametrize("hierarchy", [False, True])
def test_anchor_assignment_equals_the_dense_brute_force(hierarchy):
    from lt3d.detectors.models.anchor_head import make_anchors
    from lt3d.detectors.pointpillars import AnchorTargets, iou_thresholds

    rng = np.random.default_rng(3)
    lwh = np.array([[4.5, 2, 1.6], [10, 2.5, 3], [0.7, 0.7, 1.8], [0.4, 0.4, 1], [2, 0.8, 1.2], [0.5, 2.5, 1]])
    anchors = make_anchors((24, 24), (-9.6, -9.6), 0.8, lwh, np.full(len(lwh), -1.0))
    anchor_class = np.tile(np.repeat(np.arange(len(lwh)), 2), 24 * 24)
    pos_iou, neg_iou = iou_thresholds(lwh)
    coarse = np.array([0, 0, 1, 1, 2, 2]) if hierarchy else None
    targets = AnchorTargets(anchors, anchor_class, pos_iou, neg_iou, coarse)
    for trial in range(12):
        m = int(rng.integers(0, 25))
        labels = rng.integers(0, len(lwh), m)
        boxes = np.zeros((m, 9), np.float32)
        boxes[:, :2] = rng.uniform(-11, 11, (m, 2))  # some past the grid's edge
        boxes[:, 3:6] = lwh[labels] * rng.uniform(0.7, 1.3, (m, 3))
        boxes[:, 6] = (
            rng.choice([0.0, math.pi / 2, math.pi / 4, -math.pi], m) if trial % 3 == 0 else rng.uniform(-4, 4, m)
        )
        if trial % 2:
            boxes[:, :2] = np.round(boxes[:, :2] / 0.4) * 0.4  # centres on cell centres and borders: ties
        got = targets(boxes, labels)
        label, matched = _dense_anchor_assignment(anchors, anchor_class, pos_iou, neg_iou, coarse, boxes, labels)
        assert np.array_equal(got["anchor_label"], label), trial
        assert np.array_equal(got["pos_index"], np.flatnonzero(label[:, 0] == 1))
        # the residuals encode each positive's matched GT: decode back to it
        decoded = AnchorResidualCoder().decode(
            torch.from_numpy(got["pos_code"]), torch.from_numpy(anchors[got["pos_index"]])
        )
        expect = boxes[matched[got["pos_index"]]]
        np.testing.assert_allclose(decoded.numpy()[:, :6], expect[:, :6], atol=1e-4)


def test_points_in_boxes_pairs_equals_the_dense_test():
    from lt3d.geometry import points_in_boxes, points_in_boxes_pairs

    rng = np.random.default_rng(5)
    for trial in range(20):
        p, n = int(rng.integers(0, 2000)), int(rng.integers(0, 30))
        points = rng.uniform(-15, 15, (p, 3))
        centre = rng.uniform(-15, 15, (n, 3)) * [1, 1, 0.1]
        lwh, yaw = rng.uniform(0.3, 8, (n, 3)), rng.uniform(-4, 4, n)
        if n and p:  # points exactly on faces and corners, which both tests include
            k = min(n, p)
            corner = np.stack([lwh[:k, 0] / 2, lwh[:k, 1] / 2 * rng.choice([-1, 1], k), np.zeros(k)], axis=1)
            c, s = np.cos(yaw[:k]), np.sin(yaw[:k])
            points[:k] = centre[:k] + np.stack(
                [c * corner[:, 0] - s * corner[:, 1], s * corner[:, 0] + c * corner[:, 1], corner[:, 2]], axis=1
            )
        # Reference: each point against each box, one at a time.
        expect = [
            (i, j)
            for j in range(n)
            for i in range(p)
            if abs(math.cos(yaw[j]) * (points[i, 0] - centre[j, 0]) + math.sin(yaw[j]) * (points[i, 1] - centre[j, 1]))
            <= lwh[j, 0] / 2 + 1e-9
            and abs(
                -math.sin(yaw[j]) * (points[i, 0] - centre[j, 0]) + math.cos(yaw[j]) * (points[i, 1] - centre[j, 1])
            )
            <= lwh[j, 1] / 2 + 1e-9
            and abs(points[i, 2] - centre[j, 2]) <= lwh[j, 2] / 2 + 1e-9
        ]
        point_index, box_index = points_in_boxes_pairs(points, centre, lwh, yaw)
        got = set(zip(point_index.tolist(), box_index.tolist()))
        # Points placed on corners may round either way in the loop's scalar arithmetic ...
        assert got <= set(expect) and len(set(expect) - got) <= 2 * min(n, p), trial
        # ... and exactly as the dense (P,N) test of the same arithmetic, order included.
        dense_box, dense_point = np.nonzero(points_in_boxes(points, centre, lwh, yaw).T)
        assert np.array_equal(point_index, dense_point) and np.array_equal(box_index, dense_box), trial


def test_paste_removes_the_frames_points_inside_pasted_boxes_and_appends_the_objects():
    from lt3d.detectors.data.paste import PasteDatabase

    rng = np.random.default_rng(9)
    # Two database objects of class 1: 2 x 1 x 1 m boxes at (5, 0) and (-5, 3), yawed.
    db_boxes = np.array([[5, 0, 0, 2, 1, 1, 0.3, 0, 0], [-5, 3, 0, 2, 1, 1, -1.1, 0, 0]], np.float32)
    db_points = np.concatenate(
        [np.c_[rng.uniform(-0.3, 0.3, (4, 3)) + db_boxes[k, :3], np.zeros((4, 2))] for k in range(2)]
    ).astype(np.float32)
    db = PasteDatabase(db_boxes, np.array([1, 1]), db_points, np.array([0, 4, 8]))
    frame_points = np.c_[rng.uniform(-8, 8, (3000, 2)), rng.uniform(-0.6, 0.6, 3000), np.zeros((3000, 2))]
    own_box = np.array([[0, -6, 0, 1, 1, 1, 0, 0, 0]], np.float32)
    points, boxes, labels = db.paste(frame_points, own_box, np.array([0]), np.array([0, 6]), np.random.default_rng(0))
    assert len(boxes) == 3 and list(labels) == [0, 1, 1]  # the two objects, each once (clashes dropped)

    # Reference: a point of the frame survives unless it lies inside a pasted box (loop, by hand).
    def inside(p, b):
        dx, dy = p[0] - b[0], p[1] - b[1]
        c, s = math.cos(b[6]), math.sin(b[6])
        return abs(c * dx + s * dy) <= b[3] / 2 and abs(-s * dx + c * dy) <= b[4] / 2 and abs(p[2] - b[2]) <= b[5] / 2

    kept = [p for p in frame_points if not any(inside(p, b) for b in db_boxes)]
    assert len(kept) < len(frame_points)
    np.testing.assert_array_equal(points[: len(kept)], np.asarray(kept))
    assert sorted(map(tuple, points[len(kept) :])) == sorted(map(tuple, db_points))


def test_a_paste_database_is_reused_only_for_what_it_was_built_from(tmp_path):
    """A run folder's paste_db.npz from a failed start with another split, sweep count, minimum
    point count or class set is not pasted from (it used to be reused whatever it held).
    """
    from types import SimpleNamespace

    from lt3d.detectors.data.paste import PasteDatabase, database_key

    db = PasteDatabase(np.zeros((1, 9), np.float32), np.array([1]), np.zeros((4, 5), np.float32), np.array([0, 4]))
    source = SimpleNamespace(sample_tokens=["a", "b"], sweeps_used=3)
    key = database_key(source, 5, np.array([1, 2]))
    db.save(tmp_path / "paste_db.npz", key)
    assert PasteDatabase.built_from(tmp_path / "paste_db.npz", key)
    others = [
        database_key(SimpleNamespace(sample_tokens=["a", "c"], sweeps_used=3), 5, np.array([1, 2])),
        database_key(SimpleNamespace(sample_tokens=["a", "b"], sweeps_used=10), 5, np.array([1, 2])),
        database_key(source, 8, np.array([1, 2])),
        database_key(source, 5, np.array([1])),
    ]
    assert len(set(others) | {key}) == 5
    assert not any(PasteDatabase.built_from(tmp_path / "paste_db.npz", k) for k in others)
    np.savez(tmp_path / "old.npz", boxes=db.boxes, labels=db.labels, points=db.points, offsets=db.offsets)  # no key
    assert not PasteDatabase.built_from(tmp_path / "old.npz", key)
    (tmp_path / "cut.npz").write_bytes(b"PK\x03\x04 truncated")
    assert not PasteDatabase.built_from(tmp_path / "cut.npz", key)
    assert not PasteDatabase.built_from(tmp_path / "missing.npz", key)


def test_max_3x3_equals_torch_max_pool():
    # Ties (repeated values), -inf and maps of one row or column exercise the borders.
    gen = torch.Generator().manual_seed(0)
    for shape in [(2, 3, 7, 9), (1, 1, 1, 5), (1, 2, 6, 1), (4, 18, 32, 32)]:
        scores = torch.randint(0, 4, shape, generator=gen).float() / 4
        scores[..., 0, 0] = float("-inf")
        expected = torch.nn.functional.max_pool2d(scores, 3, stride=1, padding=1)
        assert torch.equal(max_3x3(scores), expected)
        assert torch.equal(is_peak(scores), scores == expected)
    # A view with a batch stride (a channel slice, as the heads pass it) gives the same answer.
    wide = torch.rand(2, 20, 16, 16, generator=gen)
    assert torch.equal(max_3x3(wide[:, :18]), torch.nn.functional.max_pool2d(wide[:, :18], 3, 1, 1))

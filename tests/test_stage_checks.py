"""The fusion stages' input checks against per-row brute force on generated cases: which 2D boxes
fall outside their camera's image (``check_boxes2d_in_images``) and which LiDAR boxes have no
camera rows (``no_camera_mask``), with boxes of unknown cameras and samples mixed in.
"""

import warnings

import numpy as np
import pyarrow as pa
import pytest

from lt3d.errors import LT3DError
from lt3d.fusion.stage import MAX_OUTSIDE_SHARE, OUTSIDE_TOLERANCE_PX, check_boxes2d_in_images, no_camera_mask
from lt3d.tables.schema import CAM_INTRINSIC_COLS, QUAT_WXYZ_COLS, TableKind
from lt3d.tables.table import Table


def _case(seed: int, outside_share: float):
    rng = np.random.default_rng(seed)
    samples = [f"s{i}" for i in range(7)]
    cams = ["CAM_FRONT", "CAM_BACK", "CAM_LEFT"]
    rows = [(s, c, float(rng.choice([400, 800])), float(rng.choice([225, 450]))) for s in samples for c in cams]
    rows = [r for r in rows if rng.random() > 0.15]  # some (sample, camera) pairs have no camera row
    cameras = {k: [r[i] for r in rows] for i, k in enumerate(("sample_token", "camera", "width", "height"))}
    # The rest of a cameras table: an identity pose and the principal point at the image centre.
    cameras |= {c: [1.0 if c == QUAT_WXYZ_COLS[0] else 0.0] * len(rows) for c in (*QUAT_WXYZ_COLS, "tx", "ty", "tz")}
    cameras |= dict(
        zip(
            CAM_INTRINSIC_COLS,
            ([500.0] * len(rows), [500.0] * len(rows), [r[2] / 2 for r in rows], [r[3] / 2 for r in rows]),
        )
    )
    n = 600
    box_samples = rng.choice([*samples, "s_unknown"], n)
    box_cams = rng.choice([*cams, "CAM_OTHER"], n)
    sizes = {(r[0], r[1]): (r[2], r[3]) for r in rows}
    x1, y1, x2, y2 = (np.zeros(n) for _ in range(4))
    for i in range(n):
        w, h = sizes.get((box_samples[i], box_cams[i]), (400.0, 225.0))
        x1[i], y1[i] = rng.uniform(0, w / 2), rng.uniform(0, h / 2)
        x2[i], y2[i] = rng.uniform(x1[i], w), rng.uniform(y1[i], h)
        if rng.random() < outside_share:
            x2[i] = w + rng.uniform(OUTSIDE_TOLERANCE_PX * 2, 50)
    boxes = pa.table({"sample_token": box_samples, "camera": box_cams, "x1": x1, "y1": y1, "x2": x2, "y2": y2})
    return pa.table(cameras), boxes, sizes


def _brute_force_shares(boxes: pa.Table, sizes: dict) -> dict[str, float]:
    """Per camera name: the share of its boxes with a camera row whose box leaves the image."""
    counts: dict[str, list[int]] = {}
    for row in boxes.to_pylist():
        size = sizes.get((row["sample_token"], row["camera"]))
        if size is None:
            continue
        w, h = size
        tol = OUTSIDE_TOLERANCE_PX
        out = row["x1"] < -tol or row["y1"] < -tol or row["x2"] > w + tol or row["y2"] > h + tol
        counts.setdefault(row["camera"], [0, 0])
        counts[row["camera"]][0] += 1
        counts[row["camera"]][1] += int(out)
    return {cam: bad / total for cam, (total, bad) in counts.items()}


def _as_tables(cameras: pa.Table, boxes: pa.Table, dictionary: bool):
    if dictionary:
        cameras = cameras.set_column(1, "camera", cameras.column("camera").dictionary_encode())
        boxes = boxes.set_column(0, "sample_token", boxes.column("sample_token").dictionary_encode())
    return Table(cameras, TableKind.CAMERAS), Table(boxes, TableKind.BOXES2D)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("dictionary", [False, True])
def test_boxes_outside_their_images_are_refused_exactly_when_brute_force_says_so(seed, dictionary):
    cameras, boxes, sizes = _case(seed, outside_share=[0.0, 0.01, 0.03, 0.2, 0.0, 0.5][seed])
    shares = _brute_force_shares(boxes, sizes)
    over = [cam for cam, share in shares.items() if share > MAX_OUTSIDE_SHARE]
    cams, b2d = _as_tables(cameras, boxes, dictionary)
    if over:
        with pytest.raises(LT3DError, match="different pixel scales") as raised:
            check_boxes2d_in_images("rescore", b2d, cams)
        named = [cam for cam in shares if f"camera {cam}'s" in str(raised.value)]
        assert len(named) == 1 and named[0] in over
        assert named[0] == sorted(over)[0]  # the first camera by name, as the check reports
        assert f"{100 * shares[named[0]]:.0f} %" in str(raised.value)
    else:
        check_boxes2d_in_images("rescore", b2d, cams)


@pytest.mark.parametrize("seed", range(4))
def test_no_camera_mask_equals_a_set_lookup_per_box(seed):
    cameras, boxes, _ = _case(seed, 0.0)
    lidar = pa.table({"sample_token": boxes.column("sample_token")})
    have = set(cameras.column("sample_token").to_pylist())
    expected = np.array([t not in have for t in lidar.column("sample_token").to_pylist()])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mask = no_camera_mask("rescore", Table(lidar, TableKind.BOXES3D), Table(cameras, TableKind.CAMERAS))
    assert mask.dtype == bool and (mask == expected).all()
    lost = sorted({t for t, m in zip(lidar.column("sample_token").to_pylist(), expected) if m})
    if lost:
        assert len(caught) == 1 and f"{int(expected.sum())} LiDAR box(es) in {len(lost)} sample(s)" in str(
            caught[0].message
        )
    else:
        assert not caught

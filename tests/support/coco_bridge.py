"""Runs pycocotools' COCOeval (bbox, default parameters) on Boxes2D tables: the oracle of eval2d."""

from __future__ import annotations

import contextlib
import io
import os

import numpy as np
import pytest


def import_pycocotools():
    if os.environ.get("LT3D_NO_SKIP") == "1":
        import pycocotools.cocoeval  # noqa: F401  (fail loudly in CI)
    return pytest.importorskip("pycocotools.cocoeval", reason="pycocotools is not installed")


def coco_eval(gt2d, pred, cameras, classes):
    """(stats[0], stats[1], per-class AP, per-class AP50, image ids) from pycocotools.

    Images get ids 1..N in (sample token, camera) order, annotations ids in table order.
    """
    import_pycocotools()
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    keys = sorted(zip(cameras.data.column("sample_token").to_pylist(), cameras.data.column("camera").to_pylist()))
    image_id = {k: i + 1 for i, k in enumerate(keys)}
    cat_id = {c: k + 1 for k, c in enumerate(classes)}

    def rows(table, scored):
        out = []
        xyxy = np.stack([table.col(c).astype(np.float64) for c in ("x1", "y1", "x2", "y2")], axis=1)
        for i, (s, c, lab) in enumerate(
            zip(
                table.data.column("sample_token").to_pylist(),
                table.data.column("camera").to_pylist(),
                table.data.column("label").to_pylist(),
            )
        ):
            x1, y1, x2, y2 = (float(v) for v in xyxy[i])
            ann = {"image_id": image_id[(s, c)], "category_id": cat_id[lab], "bbox": [x1, y1, x2 - x1, y2 - y1]}
            if scored:
                ann["score"] = float(table.col("score")[i])
            else:
                ann.update(id=i + 1, iscrowd=0, area=(x2 - x1) * (y2 - y1))
            out.append(ann)
        return out

    gt = COCO()
    gt.dataset = {
        "images": [{"id": i} for i in image_id.values()],
        "annotations": rows(gt2d, False),
        "categories": [{"id": i, "name": c} for c, i in cat_id.items()],
    }
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
        dt = gt.loadRes(rows(pred, True))
        ev = COCOeval(gt, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    precision = ev.eval["precision"][:, :, :, 0, 2]  # area all, 100 detections
    ap = {c: float(np.mean(precision[:, :, k])) for k, c in enumerate(classes) if (precision[:, :, k] > -1).any()}
    ap50 = {c: float(np.mean(precision[0, :, k])) for k, c in enumerate(classes) if (precision[0, :, k] > -1).any()}
    return float(ev.stats[0]), float(ev.stats[1]), ap, ap50

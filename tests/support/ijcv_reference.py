"""An independent re-implementation of the IJCV late-fusion release's final rule, the oracle of
``LateFusion.from_preset("lt3d-lf-ijcv")``.

Written from reading ``lt3d_lf/fusion.py`` (``make_fine_fusion`` with ``match_mode=class_relaxed``)
and the configs it runs with (``configs/final_*.json``, ``final_fusion_codino_swat_stage2.yaml``),
not from lt3d's code: plain Python loops per sample and camera, box corners and camera rotations
through scipy's ``Rotation``, the release's own projection (corners more than 0.5 m in front, pixel coordinates cast to
int32, the box of the visible corners clipped to the image) and its own solver (``lap.lapjv`` with
the extended cost matrix and the cost limit 1 - 1e-6). The numbers below are the release's; the
lt3d preset keeps its own copy in ``lt3d/fusion/presets/latefusion.json``, and a test compares the two.
"""

from __future__ import annotations

import numpy as np

VIEWS = ["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"]
SCORE_2D_THRESH = 0.15
DEFAULT_3D_THRESH = 0.10
THRESH_3D = {
    "adult": 0.08,
    "barrier": 0.08,
    "bicycle": 0.04,
    "bus": 0.04,
    "car": 0.08,
    "child": 0.08,
    "construction_vehicle": 0.08,
    "construction_worker": 0.04,
    "debris": 0.15,
    "emergency_vehicle": 0.04,
    "pushable_pullable": 0.08,
    "stroller": 0.08,
    "traffic_cone": 0.12,
    "trailer": 0.08,
    "truck": 0.06,
}
RESCUE = {
    "bicycle",
    "child",
    "construction_vehicle",
    "construction_worker",
    "debris",
    "emergency_vehicle",
    "personal_mobility",
    "police_officer",
    "pushable_pullable",
    "stroller",
    "trailer",
}
RESCUE_THRESH = 0.05
COEFF = {
    "adult": 0.1,
    "barrier": 0.216,
    "bicycle": 0.72,
    "bus": 0.7,
    "car": 0.17,
    "child": 1.512,
    "construction_vehicle": 0.5,
    "construction_worker": 1.152,
    "debris": 0.52416,
    "emergency_vehicle": 1.672,
    "motorcycle": 0.4,
    "personal_mobility": 1.672,
    "police_officer": 1.856,
    "pushable_pullable": 1.56,
    "stroller": 1.35,
    "traffic_cone": 0.36,
    "trailer": 0.44,
    "truck": 0.4,
}
PRIOR = 0.1
UNMATCHED = 0.20
RELAXED_IOU, IOA_DET, CENTRE_SCORE = 0.30, 0.70, 0.51


def corners(row: dict) -> np.ndarray:
    """(8, 3) corners of a box row (x, y, z, length, width, height, yaw): the box's half extents
    turned by its yaw (scipy's rotation) and moved to its centre.
    """
    from scipy.spatial.transform import Rotation

    half = np.array([row["length"], row["width"], row["height"]]) / 2
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=float)
    turn = Rotation.from_euler("z", row["yaw"]).as_matrix()
    return (signs * half) @ turn.T + [row["x"], row["y"], row["z"]]


def release_projection(pts: np.ndarray, cam: dict) -> tuple[float, float, float, float] | None:
    """The release's image box of one box's corners in one camera, or None where it has none."""
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_quat([cam["qx"], cam["qy"], cam["qz"], cam["qw"]]).as_matrix()  # camera -> frame
    in_cam = (pts - [cam["tx"], cam["ty"], cam["tz"]]) @ rot
    valid = in_cam[:, 2] > 0.5
    if not valid.any():
        return None
    k = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        img = (in_cam / in_cam[:, 2:3]) @ k.T
    px = img[valid, :2].astype(np.int32)
    x1, x2 = np.clip(px[:, 0].min(), 0, cam["width"]), np.clip(px[:, 0].max(), 0, cam["width"])
    y1, y2 = np.clip(px[:, 1].min(), 0, cam["height"]), np.clip(px[:, 1].max(), 0, cam["height"])
    if x2 - x1 <= 0 or y2 - y1 <= 0:
        return None
    return float(x1), float(y1), float(x2), float(y2)


def match_score(proj, det, name_3d: str, name_2d: str) -> float:
    """The class_relaxed score of one pair (0 when not valid), in float32 as the release."""
    f = np.float32
    px1, py1, px2, py2 = map(f, proj)
    dx1, dy1, dx2, dy2 = map(f, det)
    inter = max(min(px2, dx2) - max(px1, dx1), f(0)) * max(min(py2, dy2) - max(py1, dy1), f(0))
    area_p = max(px2 - px1, f(0)) * max(py2 - py1, f(0))
    area_d = max(dx2 - dx1, f(0)) * max(dy2 - dy1, f(0))
    union = area_p + area_d - inter
    iou = inter / union if union > 0 else f(0)
    ioa = inter / area_d if area_d > 0 else f(0)
    cx, cy = f(0.5) * (dx1 + dx2), f(0.5) * (dy1 + dy2)
    inside = px1 <= cx <= px2 and py1 <= cy <= py2
    compatible = name_3d == name_2d or (name_3d == "adult" and name_2d == "child")
    if not (compatible and (iou >= RELAXED_IOU or ioa >= IOA_DET or inside)):
        return 0.0
    return float(max(iou, ioa, CENTRE_SCORE if inside else 0.0))


def fuse_sample(boxes: list[dict], cams: dict[str, dict], dets: dict[str, list[dict]]) -> list[dict]:
    """One sample: ``boxes`` LiDAR rows, ``cams`` camera name -> row, ``dets`` camera -> 2D rows.
    Returns, per input box, {"kept", "score", "label", "branch"}.
    """
    import lap

    out = []
    for b in boxes:
        s3 = np.float32(b["score"])
        base = s3 > np.float32(THRESH_3D.get(b["label"], DEFAULT_3D_THRESH))
        rescue = not base and b["label"] in RESCUE and s3 > np.float32(RESCUE_THRESH)
        out.append(
            {
                "kept": bool(base or rescue),
                "rescue": rescue,
                "score": float(s3),
                "label": b["label"],
                "fused": False,
                "projected": False,
                "branch": "dropped",
                "camera": None,
                "match_score": 0.0,
            }
        )
    cand = [i for i, o in enumerate(out) if o["kept"]]
    pts = {i: corners(boxes[i]) for i in cand}
    views = VIEWS + sorted(set(cams) - set(VIEWS))
    for view in views:
        if view not in cams:
            continue
        projected = [(i, p) for i in cand if (p := release_projection(pts[i], cams[view])) is not None]
        det = [d for d in dets.get(view, []) if d["score"] >= SCORE_2D_THRESH]
        matched_here = set()
        if projected and det:
            score = np.array(
                [
                    [match_score(p, (d["x1"], d["y1"], d["x2"], d["y2"]), boxes[i]["label"], d["label"]) for d in det]
                    for i, p in projected
                ]
            )
            _, _, col_to_row = lap.lapjv(1 - score, extend_cost=True, cost_limit=1 - 1e-6)
            for j, r in enumerate(col_to_row):
                if r < 0:
                    continue
                i, d = projected[r][0], det[j]
                name_3d, s3 = boxes[i]["label"], float(np.float32(boxes[i]["score"]))
                s2 = d["score"]
                if name_3d == d["label"]:
                    a, b = COEFF[d["label"]] * s2, s3
                    num, rest = a * b / PRIOR, (1 - a) * (1 - b) / (1 - PRIOR)
                    f = num / (num + rest) if num + rest != 0 else float("inf")
                    branch = "fused" if np.isfinite(f) and f >= 0 else "rule_overflow"
                else:  # a LiDAR adult matched by a 2D child: relabelled with the 2D score
                    f, branch = s2, "relabelled"
                matched_here.add(i)
                o = out[i]
                if not o["fused"] or f > o["score"]:
                    o.update(
                        score=f,
                        label=d["label"],
                        fused=True,
                        branch=branch,
                        camera=view,
                        match_score=float(score[r, j]),
                    )
        for i, _ in projected:
            o = out[i]
            o["projected"] = True
            if i not in matched_here and not o["fused"]:
                o["score"] = float(np.float32(boxes[i]["score"])) * (0.0 if o["rescue"] else UNMATCHED)
                o["branch"] = "rescue_unmatched" if o["rescue"] else "down_weighted"
    for i in cand:
        o = out[i]
        if o["rescue"] and not o["fused"]:
            o["score"], o["branch"] = 0.0, "rescue_unmatched"
        elif not o["projected"]:
            o["branch"] = "unseen"
    return out


def fuse_tables(lidar: list[dict], cameras: list[dict], boxes2d: list[dict]) -> list[dict]:
    """The rule over whole tables given as lists of row dicts (in LiDAR row order)."""
    by_sample: dict[str, list[int]] = {}
    for i, b in enumerate(lidar):
        by_sample.setdefault(b["sample_token"], []).append(i)
    cams: dict[str, dict[str, dict]] = {}
    for c in cameras:
        cams.setdefault(c["sample_token"], {})[c["camera"]] = c
    dets: dict[str, dict[str, list[dict]]] = {}
    for d in boxes2d:
        dets.setdefault(d["sample_token"], {}).setdefault(d["camera"], []).append(d)
    result: list[dict] = [{}] * len(lidar)
    for sample, rows in by_sample.items():
        for i, o in zip(rows, fuse_sample([lidar[i] for i in rows], cams.get(sample, {}), dets.get(sample, {}))):
            result[i] = o
    return result

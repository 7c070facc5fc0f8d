"""What the LT3D study is, as data: its groups and table columns, its six trainings, the split
settings are chosen on and the one every row is reported on, and each row's base for the paired
gaps.
"""

GROUPS = ("Many", "Medium", "Few", "All")
# A row's figures: "<group>@<LCA level>", in the tables' column order.
KEYS = tuple(f"{g}@{lvl}" for g in GROUPS for lvl in ("0", "1"))
MIN_VAL_BOXES = 5
DIST_EDGES_M = "0,10,20,30,40,50"
# Trainings: run name -> (detector, extra train flags).
TRAININGS = {
    "fcos3d": ("fcos3d", ()),
    "centernet2": ("centernet2", ()),
    "pointpillars": ("pointpillars", ("--no-hierarchy",)),
    "pointpillars_hier": ("pointpillars", ("--hierarchy",)),
    "centerpoint": ("centerpoint", ("--no-hierarchy",)),
    "centerpoint_hier": ("centerpoint", ("--hierarchy",)),
}
# The split settings are chosen on (the radius sweeps, the late-fusion calibration) and the
# held-out split every row is reported on.
TUNE, REPORT = "val", "test"
# Runs whose tuning-split detections a later step reads; the others are detected on REPORT only.
TRAIN_DETECTIONS = ("fcos3d", "centernet2", "pointpillars_hier", "centerpoint_hier")
# Each row that changes one thing, and the row it changes: over seeds, gaps.md reports the paired
# gap (same seed: the fused row holds the very boxes of its base), on which a finding rests.
BASES = {
    "PointPillars + hierarchy": "PointPillars",
    "PointPillars + hierarchy + filter": "PointPillars + hierarchy",
    "CenterPoint + hierarchy": "CenterPoint",
    "CenterPoint + hierarchy + filter": "CenterPoint + hierarchy",
    "CenterPoint + hierarchy + rescore": "CenterPoint + hierarchy",
    "CenterPoint + hierarchy + filter + rescore": "CenterPoint + hierarchy + rescore",
    "CenterPoint + hierarchy + late fusion": "CenterPoint + hierarchy",
    "CenterPoint + hierarchy + IJCV late fusion": "CenterPoint + hierarchy + late fusion",
    "CenterPoint + hierarchy ⊕ PointPillars + hierarchy": "CenterPoint + hierarchy",
}
# The ensemble rows' rule (lt3d-fuse ensemble's defaults: WBF, rotated BEV IoU 0.55, class-aware).
ENSEMBLE = ("--method", "wbf", "--iou", 0.55)
# Scene-bootstrap replicates behind each seed's paired comparison of a row with its base.
SCENE_BOOTSTRAP = 1000

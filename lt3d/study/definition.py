"""What the LT3D study is, as data: its groups and table columns, its six trainings, the split
settings are chosen on and the one every row is reported on, and each row's base for the paired
gaps.
"""

GROUPS = ("Many", "Medium", "Few", "All")
# A row's figures: "<group>@<LCA level>", in the tables' column order.
KEYS = tuple(f"{g}@{lvl}" for g in GROUPS for lvl in ("0", "1"))
MIN_VAL_BOXES = 5
DIST_EDGES_M = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0)  # the distance bins each row is also scored in
# Trainings: run name -> (detector, config fields set on the preset).
TRAININGS: dict[str, tuple[str, tuple[tuple[str, bool], ...]]] = {
    "fcos3d": ("fcos3d", ()),
    "centernet2": ("centernet2", ()),
    "pointpillars": ("pointpillars", (("hierarchy", False),)),
    "pointpillars_hier": ("pointpillars", (("hierarchy", True),)),
    "centerpoint": ("centerpoint", (("hierarchy", False),)),
    "centerpoint_hier": ("centerpoint", (("hierarchy", True),)),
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
# The radii the filter's radius is chosen from on TUNE, metres.
SWEEP_RADII_M = (1.0, 2.0, 4.0, 8.0, 16.0)
# The radius a study filters with when its sweep found no radius better than no filter.
FALLBACK_RADIUS_M = 8.0
# Scene-bootstrap replicates behind each seed's paired comparison of a row with its base.
SCENE_BOOTSTRAP = 1000

"""Group means of per-class APs, the one rule every report uses: a group averages the classes
that have GT in the evaluated split.
"""

from __future__ import annotations

import numpy as np

from lt3d.eval.config import EvalConfig


def group_means(
    per_class_mean: dict[int, np.ndarray], npos: np.ndarray, cfg: EvalConfig
) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]], dict[str, dict[str, int]]]:
    """(groups, groups_ap0, group_classes) from each LCA level's (C,) per-class mean AP.

    Group means average the classes that have GT in the evaluated split: a class without GT has
    no AP to speak of (n/a, NaN), and counting it as 0 would cap a Few mean by the split's luck.
    The devkit's rule (AP 0, as in mean_ap, kept for parity) is reported beside as groups_ap0.
    """
    has_gt = npos > 0
    groups: dict[str, dict[str, float]] = {}
    groups_ap0: dict[str, dict[str, float]] = {}
    group_classes: dict[str, dict[str, int]] = {}
    for group, members in [*cfg.taxonomy.groups.items(), ("All", cfg.class_names)]:
        idx = np.array([cfg.taxonomy.index(c) for c in members], dtype=np.int64)
        with_gt = idx[has_gt[idx]] if len(idx) else idx
        groups[group] = {
            str(level): float(mean[with_gt].mean()) if len(with_gt) else float("nan")
            for level, mean in per_class_mean.items()
        }
        groups_ap0[group] = {
            str(level): float(mean[idx].mean()) if len(idx) else float("nan") for level, mean in per_class_mean.items()
        }
        group_classes[group] = {"averaged": int(len(with_gt)), "classes": int(len(idx))}
    return groups, groups_ap0, group_classes


def class_group_means(class_ap: np.ndarray, npos: np.ndarray, cfg: EvalConfig) -> dict[str, float]:
    """Group -> mean of one level's (C,) per-class AP over the group's classes with GT."""
    return {g: v["0"] for g, v in group_means({0: class_ap}, npos, cfg)[0].items()}

"""Which protocol scores a prediction table when none is named, and what to do when the labels of
the predictions and the protocol disagree.

Every nuScenes detector writes the devkit's 10 classes; LT3D detectors write 18; AV2 ones 26.
The labels say which protocol the user means: 10-class predictions are scored by ``nuscenes`` (the
GT's raw ``category`` column maps an LT3D ground truth onto its 10 classes), LT3D labels by
``nuscenes-lt3d``, AV2 labels by ``av2-lt3d``. When the labels fit none of a named protocol's
classes the error names the fix: the protocol that fits, or a relabel with how many boxes of which
classes it would drop.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from lt3d.errors import LT3DError
from lt3d.eval.config import EvalConfig
from lt3d.tables.table import Table, unique_strings
from lt3d.taxonomy import load_taxonomy

PROTOCOL_OF_TAXONOMY = {"nuscenes": "nuscenes", "nuscenes-lt3d": "nuscenes-lt3d", "av2": "av2-lt3d"}
WHY = {
    "nuscenes": "the predictions use the devkit's 10 nuScenes classes",
    "nuscenes-lt3d": "the predictions use the 18 LT3D classes",
    "av2-lt3d": "the predictions use AV2 classes",
}


def fitting_protocols(labels: set[str]) -> list[str]:
    """The built-in protocols whose taxonomy holds every label, most specific first."""
    out = []
    for taxonomy, protocol in (("nuscenes", "nuscenes"), ("nuscenes-lt3d", "nuscenes-lt3d"), ("av2", "av2-lt3d")):
        if labels <= set(load_taxonomy(taxonomy).classes):
            out.append(protocol)
    return out


def infer_protocol(gt: Table, pred: Table) -> tuple[str, str]:
    """(protocol, the reason in words) for scoring ``pred`` against ``gt`` when none was named.

    The predictions' labels decide: their declared taxonomy where it fits, else the GT's where
    the labels fit it, else the first protocol that holds them all. An LT3D or AV2
    ground truth scores 10-class predictions under ``nuscenes`` only through its raw
    ``category`` column (which ``lt3d-fuse gt`` exports).
    """
    labels = set(unique_strings(pred, "label"))
    gt_protocol = PROTOCOL_OF_TAXONOMY.get(gt.taxonomy or "", "nuscenes-lt3d")
    declared = PROTOCOL_OF_TAXONOMY.get(pred.taxonomy or "")
    if not labels:
        return gt_protocol, "the predictions are empty; the GT's taxonomy decides"
    candidates = fitting_protocols(labels)
    if declared in candidates:
        return declared, WHY[declared]
    if gt_protocol in candidates:
        return gt_protocol, f"the predictions' classes are {gt.taxonomy or 'nuscenes-lt3d'} classes, as the GT's"
    if candidates:
        return candidates[0], WHY[candidates[0]]
    raise LT3DError(
        f"the predictions' labels fit no protocol ({', '.join(sorted(labels)[:8])}); read them with "
        "their taxonomy named (`taxonomy`) or relabel them (lt3d-fuse convert --to-taxonomy)"
    )


def labels_for_protocol(pred: Table, cfg: EvalConfig, where: str) -> Table:
    """``pred`` declared in the protocol's taxonomy when its labels are that taxonomy's classes;
    otherwise an LT3DError naming the fix (another protocol, or a relabel and what it drops).
    """
    if pred.taxonomy == cfg.taxonomy.name:
        return pred
    labels = set(unique_strings(pred, "label"))
    if labels <= set(cfg.class_names):
        return replace(pred, taxonomy=cfg.taxonomy.name)
    fits = [p for p in fitting_protocols(labels) if p != cfg.name]
    fixes = [f"`protocol='{p}'`" for p in fits]
    if pred.taxonomy is not None:
        fixes.append(
            f"lt3d-fuse convert {where} --to-taxonomy {cfg.taxonomy.name} -o ... ({relabel_effect(pred, cfg)})"
        )
    outside = sorted(labels - set(cfg.class_names))
    raise LT3DError(
        f"{where}: labels not in protocol '{cfg.name}' ({', '.join(outside[:6])}"
        f"{' ...' if len(outside) > 6 else ''}); "
        + ("fix: " + " or ".join(fixes) if fixes else "relabel them into its taxonomy")
    )


def relabel_effect(pred: Table, cfg: EvalConfig) -> str:
    """What relabelling ``pred`` into the protocol's taxonomy keeps, in words: "keeps 950 of 1000
    boxes; drops every pedestrian (50)" — a class dropped wholesale is named.
    """
    from lt3d.taxonomy import class_mapping

    source = load_taxonomy(pred.label_taxonomy)
    mapping = class_mapping(source, cfg.taxonomy)
    labels = pred.col("label").astype(str)
    names, counts = np.unique(labels, return_counts=True)
    dropped = {n: int(c) for n, c in zip(names, counts) if mapping.get(n) is None}
    kept = len(labels) - sum(dropped.values())
    text = f"keeps {kept} of {len(labels)} boxes"
    if dropped:
        text += "; drops every " + ", ".join(f"{n} ({c})" for n, c in sorted(dropped.items(), key=lambda x: -x[1]))
    return text

"""The study's tables: each row's figures from its report, the one-seed table, the mean ± sd
table over seeds, and the paired gaps over seeds and scenes (markdown and CSV).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lt3d.study.definition import BASES, GROUPS, KEYS, REPORT, SCENE_BOOTSTRAP
from lt3d.study.plots import seed_bars


def val_counts(gt_dir: Path) -> dict[str, int]:
    import pyarrow.parquet as pq

    from lt3d.taxonomy import load_taxonomy

    labels = pq.read_table(gt_dir / "gt.parquet", columns=["label", "num_lidar_pts", "num_radar_pts"])
    pts = labels.column("num_lidar_pts").to_numpy() + labels.column("num_radar_pts").to_numpy()
    names = [n for n, p in zip(labels.column("label").to_pylist(), pts) if p > 0]  # what the evaluator keeps
    return {c: names.count(c) for c in load_taxonomy("nuscenes-lt3d").classes}


def summary_row(summary: dict[str, Any]) -> dict[str, float]:
    groups = summary["lt3d"]["groups"]
    return {f"{g}@{lvl}": 100 * groups[g][lvl] for g in GROUPS for lvl in ("0", "1")}


def write_table(out: Path, rows: dict[str, dict[str, float]], took: str, preset: str, counts: dict[str, Any]) -> str:
    from lt3d.eval.numbers import format_ap
    from lt3d.files import write_text

    head = "| method | " + " | ".join(f"{g} (LCA 0 / 1)" for g in GROUPS) + " |"
    lines = [head, "|" + "---|" * (len(GROUPS) + 1)]
    for name, r in rows.items():
        lines.append(
            f"| {name} | "
            + " | ".join(f"{format_ap(r[f'{g}@0'], 1)} / {format_ap(r[f'{g}@1'], 1)}" for g in GROUPS)
            + " |"
        )
    few = min(counts.values())
    md = "\n".join(lines) + (
        f"\n\nmAP % on the held-out {REPORT} split ({preset} presets); {took}; fewest {REPORT} "
        f"boxes of a class: {few}.\n"
    )
    write_text(out / "table.md", md)
    csv = ["method," + ",".join(f"{g}_lca{lvl}" for g in GROUPS for lvl in ("0", "1"))]
    csv += [
        f"{name}," + ",".join(f"{r[f'{g}@{lvl}']:.4f}" for g in GROUPS for lvl in ("0", "1"))
        for name, r in rows.items()
    ]
    write_text(out / "table.csv", "\n".join(csv) + "\n")
    return md


def method_label(method: str, details: list[str]) -> str:
    """``method (detail)``, or with several seeds whose details differ ``method (d0, d1, ...)``."""
    if not any(details):
        return method
    unique = list(dict.fromkeys(details))
    return f"{method} ({unique[0]})" if len(unique) == 1 else f"{method} ({', '.join(details)} per seed)"


def write_seed_table(
    out: Path,
    per_seed: dict[int, dict[str, dict[str, float]]],
    labels: dict[str, str],
    took: str,
    preset: str,
    world_seed: int,
    counts: dict[str, Any],
    intervals: dict[str, dict[str, dict[str, float]]] | None = None,
) -> str:
    """table.md / table.csv of mean ± sd (sample sd, n - 1) over the seeds' rows, and table.png;
    with ``intervals`` (method -> "<group>@<level>" -> {value, lo, hi}, fractions: the
    scene-bootstrap interval of the seed mean) each LCA 0 cell also shows [lo, hi], and
    intervals.csv holds them all.
    """
    from lt3d.eval.numbers import format_ap
    from lt3d.eval.seed_stats import Spread
    from lt3d.files import write_text

    seeds = list(per_seed)

    def stats(method: str, key: str) -> tuple[float, float]:
        spread = Spread.of([per_seed[s][method][key] for s in seeds])
        return spread.mean, spread.sd

    def cell(method: str, key: str) -> str:
        mean, sd = stats(method, key)
        if mean != mean:
            return "n/a"
        text = f"{format_ap(mean, 1)} ± {format_ap(sd, 1)}"
        if intervals is not None and key.endswith("@0"):
            ci = intervals[method][key]
            text += f" [{format_ap(ci['lo'], 1, 100)}, {format_ap(ci['hi'], 1, 100)}]"
        return text

    shown = "LCA 0 [95 % CI] / 1" if intervals is not None else "LCA 0 / 1"
    lines = [
        "| method | " + " | ".join(f"{g} ({shown})" for g in GROUPS) + " | All (LCA 0) per seed |",
        "|" + "---|" * (len(GROUPS) + 2),
    ]
    for method, label in labels.items():
        per = ", ".join(format_ap(per_seed[s][method]["All@0"], 1) for s in seeds)
        lines.append(
            f"| {label} | "
            + " | ".join(f"{cell(method, f'{g}@0')} / {cell(method, f'{g}@1')}" for g in GROUPS)
            + f" | {per} |"
        )
    few = min(counts.values())
    md = "\n".join(lines) + (
        f"\n\nmAP % on the held-out {REPORT} split ({preset} presets), mean ± sd over training seeds "
        f"{', '.join(map(str, seeds))} (one world, seed {world_seed}); {took}; fewest {REPORT} "
        f"boxes of a class: {few}. Each seed's own table: seed<N>/table.md.\n"
    )
    if intervals is not None:
        md += (
            f"[lo, hi]: the 95 % scene-bootstrap interval of the seed mean ({SCENE_BOOTSTRAP} draws of the "
            f"{REPORT} scenes, every seed's table scored on each draw: `lt3d-fuse compare --mean`), the "
            "uncertainty the choice of test scenes leaves; ± sd is the trainings'. LCA 1 and the rest in "
            "intervals.csv.\n"
        )
        rows = ["method,key,value,lo,hi"]
        rows += [
            f"{method},{key},{ci['value']:.6f},{ci['lo']:.6f},{ci['hi']:.6f}"
            for method in labels
            for key, ci in intervals[method].items()
        ]
        write_text(out / "intervals.csv", "\n".join(rows) + "\n")
    write_text(out / "table.md", md)
    csv = ["method," + ",".join(f"{k.replace('@', '_lca')}_{m}" for k in KEYS for m in ("mean", "sd"))]
    csv += [f"{method}," + ",".join(f"{v:.4f}" for k in KEYS for v in stats(method, k)) for method in labels]
    write_text(out / "table.csv", "\n".join(csv) + "\n")
    shown_ci = None
    if intervals is not None:
        shown_ci = {
            labels[m]: [(100 * intervals[m][f"{g}@0"]["lo"], 100 * intervals[m][f"{g}@0"]["hi"]) for g in GROUPS]
            for m in labels
        }
    seed_bars(out, {labels[m]: [stats(m, f"{g}@0") for g in GROUPS] for m in labels}, seeds, shown_ci)
    return md


def scenes_agree(intervals: list[dict[str, float]], mean_gap: float) -> int:
    """How many seeds' paired scene-bootstrap intervals exclude 0 on the side of ``mean_gap``."""
    if mean_gap != mean_gap or mean_gap == 0:
        return 0
    return sum((d["lo"] > 0) if mean_gap > 0 else (d["hi"] < 0) for d in intervals)


def write_gap_table(
    out: Path,
    per_seed: dict[int, dict[str, dict[str, float]]],
    labels: dict[str, str],
    scene_gaps: dict[int, dict[str, dict[str, Any]]],
) -> str:
    """gaps.md / gaps.csv: each BASES row minus its base, seed by seed, at LCA 0 and 1 per group:
    mean ± sd of the paired gaps in mAP points, how many seeds go up / down, whether the gap is
    called over seeds (``PairedGap.called``), and in how many seeds the paired scene-bootstrap
    interval excludes 0 on the same side (called over scenes when all do); gaps_scenes.csv holds
    each seed's scene-bootstrap difference and interval.
    """
    from lt3d.eval.numbers import format_ap
    from lt3d.eval.seed_stats import PairedGap
    from lt3d.files import write_text

    seeds = list(per_seed)

    pairs = [m for m in labels if m in BASES]
    gaps = {
        (m, k): PairedGap.of([per_seed[s][m][k] for s in seeds], [per_seed[s][BASES[m]][k] for s in seeds])
        for m in pairs
        for k in KEYS
    }
    agree = {
        (m, k): scenes_agree([scene_gaps[s][m][k] for s in seeds], gaps[m, k].spread.mean) for m in pairs for k in KEYS
    }

    def cell(m: str, k: str) -> str:
        g = gaps[m, k]
        s = g.spread
        if s.mean != s.mean:
            return "n/a"
        text = f"{s.mean:+.1f} ± {format_ap(s.sd, 1)} ({g.up}↑ {g.down}↓; scenes {agree[m, k]}/{len(seeds)})"
        both = g.called and agree[m, k] == len(seeds)
        return f"**{text}**{' ✓' if both else ''}" if g.called else text

    lines = ["| change | from | " + " | ".join(f"{g} (LCA 0)" for g in GROUPS) + " |", "|" + "---|" * (len(GROUPS) + 2)]
    for m in pairs:
        lines.append(f"| {labels[m]} | {labels[BASES[m]]} | " + " | ".join(cell(m, f"{g}@0") for g in GROUPS) + " |")
    md = "\n".join(lines) + (
        f"\n\nPaired gaps in mAP points (a row minus the row it changes, seed by seed: training seeds "
        f"{', '.join(map(str, seeds))}), mean ± sd over the seeds, and how many seeds go up (↑) or down (↓). "
        "**Bold**: called a finding over training seeds (every seed moves the same way and |mean| > sd); the rest "
        f'are not. "scenes k/n": in k of the n seeds the paired {SCENE_BOOTSTRAP}-draw scene-bootstrap 95 % '
        "interval of the gap excludes 0 on the same side (`lt3d-fuse compare` on the report split); ✓: called "
        "over both sources of variation, seeds and scenes. LCA 1 in gaps.csv; each seed's interval in "
        "gaps_scenes.csv.\n"
    )
    write_text(out / "gaps.md", md)
    csv = [
        "method,base,"
        + ",".join(
            f"{k.replace('@', '_lca')}_{c}"
            for k in KEYS
            for c in ("mean", "sd", "up", "down", "called", "scenes_agree")
        )
    ]
    for m in pairs:
        cells = []
        for k in KEYS:
            g = gaps[m, k]
            cells += [
                f"{g.spread.mean:.4f}",
                f"{g.spread.sd:.4f}",
                str(g.up),
                str(g.down),
                str(int(g.called)),
                str(agree[m, k]),
            ]
        csv.append(f"{m},{BASES[m]}," + ",".join(cells))
    write_text(out / "gaps.csv", "\n".join(csv) + "\n")
    scenes = ["method,base,seed,key,delta,lo,hi,p_better"]
    for m in pairs:
        for s in seeds:
            for k in KEYS:
                d = scene_gaps[s][m][k]
                scenes.append(
                    f"{m},{BASES[m]},{s},{k},{d['delta']:.4f},{d['lo']:.4f},{d['hi']:.4f},{d['p_better']:.4f}"
                )
    write_text(out / "gaps_scenes.csv", "\n".join(scenes) + "\n")
    return md


def write_ensemble_table(out: Path, report: dict[str, Any], gains: dict[int, dict[str, dict[str, Any]]]) -> str:
    """ensemble.md: the seeds' ensembled table's figures on REPORT with its scene-bootstrap interval
    (``report``: its metrics_summary.json), and its gain over each seed's own table (``gains``:
    seed -> group -> the paired comparison's {delta, lo, hi}), mean ± sd over the seeds.
    """
    from lt3d.eval.numbers import format_ap
    from lt3d.eval.seed_stats import Spread
    from lt3d.files import write_text

    seeds = list(gains)
    row = summary_row(report)
    boot = report["bootstrap"]["groups"]
    lines = [
        "| method | " + " | ".join(f"{g} (LCA 0) [95 % CI]" for g in GROUPS) + " |",
        "|" + "---|" * (len(GROUPS) + 1),
        f"| CenterPoint + hierarchy, seeds {', '.join(map(str, seeds))} ensembled (WBF) | "
        + " | ".join(f"{row[f'{g}@0']:.1f} [{100 * boot[g]['lo']:.1f}, {100 * boot[g]['hi']:.1f}]" for g in GROUPS)
        + " |",
    ]
    cells = []
    for g in GROUPS:
        gain = Spread.of([100 * gains[s][g]["delta"] for s in seeds])
        agree = scenes_agree([gains[s][g] for s in seeds], gain.mean)
        cells.append(f"{gain.mean:+.1f} ± {format_ap(gain.sd, 1)} (scenes {agree}/{len(seeds)})")
    lines.append("| minus each seed's own table | " + " | ".join(cells) + " |")
    md = (
        "\n".join(lines) + f"\n\nThe {len(seeds)} training seeds' CenterPoint + hierarchy tables on {REPORT} fused by "
        "`lt3d-fuse ensemble` (weighted boxes fusion, rotated BEV IoU 0.55): one table, so its interval is the "
        f"{SCENE_BOOTSTRAP}-draw scene bootstrap (`eval --bootstrap`), and its gain is the ensemble minus each seed's "
        'own table, mean ± sd over the seeds in mAP points; "scenes k/n": in k seeds the paired scene-bootstrap '
        "95 % interval of that gain excludes 0 on the same side.\n"
    )
    write_text(out / "ensemble.md", md)
    return md

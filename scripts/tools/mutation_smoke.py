"""Mutation smoke test: break the project on purpose and check that the test suite notices.

Each mutation below replaces one exact piece of source (a protocol value, a projection term, a
tie rule, a comparison, a fusion factor) in a temporary copy of the tracked files, then runs the
tests that guard it against that copy. A mutation the tests do not catch is a hole in the suite.
An unmutated copy is run first: it must pass, so that a failure means the mutation was seen.

    python scripts/tools/mutation_smoke.py            # all mutations
    python scripts/tools/mutation_smoke.py --only tie-rule filter-strict

Not part of CI's default run (about a minute per mutation on 2 cores). Exit status 1 when a
mutation survives or the baseline fails.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

EVAL_PARITY = ("tests/test_eval_parity.py",)
FUSION_NO_REAL = ("tests/test_fusion.py", "-k", "not real_nuscenes")


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTATIONS = (
    Mutation(
        "nuscenes-barrier-range-40",
        "lt3d/taxonomy/data/nuscenes.json",
        '"barrier": 30\n',
        '"barrier": 40\n',
        EVAL_PARITY,
    ),
    Mutation("nuscenes-car-range-60", "lt3d/taxonomy/data/nuscenes.json", '"car": 50,', '"car": 60,', EVAL_PARITY),
    Mutation(
        "nuscenes-min-recall-0.2",
        "lt3d/eval/configs/nuscenes.json",
        '"min_recall": 0.1,',
        '"min_recall": 0.2,',
        EVAL_PARITY,
    ),
    Mutation(
        "nuscenes-min-precision-0.2",
        "lt3d/eval/configs/nuscenes.json",
        '"min_precision": 0.1,',
        '"min_precision": 0.2,',
        EVAL_PARITY,
    ),
    Mutation(
        "nuscenes-thresholds-0.5-1-2-3",
        "lt3d/eval/configs/nuscenes.json",
        "  2.0,\n  4.0\n",
        "  2.0,\n  3.0\n",
        EVAL_PARITY,
    ),
    Mutation(
        "lt3d-debris-range-40", "lt3d/taxonomy/data/nuscenes-lt3d.json", '"debris": 30\n', '"debris": 40\n', EVAL_PARITY
    ),
    Mutation(
        "projection-cx-cy-swapped",
        "lt3d/cameras/projection.py",
        "u = fx * corners_cam[i, 0] / z + cx\n            v = fy * corners_cam[i, 1] / z + cy",
        "u = fx * corners_cam[i, 0] / z + cy\n            v = fy * corners_cam[i, 1] / z + cx",
        FUSION_NO_REAL,
    ),
    Mutation(
        "tie-rule-lower-index-first",
        "lt3d/eval/inputs.py",
        "np.lexsort((-pred.order[rows], -pred.score[rows]",
        "np.lexsort((pred.order[rows], -pred.score[rows]",
        ("tests/test_eval.py", *EVAL_PARITY),
    ),
    Mutation(
        "numpy-matcher-threshold-inclusive",
        "lt3d/eval/matching.py",
        "hit = best_d < thresholds[t]",
        "hit = best_d <= thresholds[t]",
        ("tests/test_eval.py",),
    ),
    Mutation(
        "filter-less-or-equal",
        "lt3d/fusion/filter.py",
        "keep = ~filtered | (distance < radius)",
        "keep = ~filtered | (distance <= radius)",
        FUSION_NO_REAL,
    ),
    Mutation(
        "rescore-up-1.3", "lt3d/fusion/rescore.py", "up_factor: float = 1.25", "up_factor: float = 1.3", FUSION_NO_REAL
    ),
    Mutation(
        "rescore-down-0.7",
        "lt3d/fusion/rescore.py",
        "down_factor: float = 0.75",
        "down_factor: float = 0.7",
        FUSION_NO_REAL,
    ),
)


def tracked_copy(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, check=True, capture_output=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, target)


def run_tests(copy: Path, tests: tuple[str, ...]) -> tuple[int, str]:
    env = dict(
        os.environ,
        PYTHONPATH=str(copy),
        LT3D_NO_SKIP="1",
        NUMBA_CACHE_DIR=str(copy / ".numba"),
        LT3D_SHARED_REAL=str(Path(os.environ.get("LT3D_SHARED_REAL", REPO.parent / "shared/data/real")).resolve()),
    )
    # Make sure the copy, not the editable install, is what the tests import.
    check = subprocess.run(
        [sys.executable, "-c", "import lt3d; print(lt3d.__file__)"],
        cwd=copy,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not check.startswith(str(copy)):
        raise SystemExit(f"the copy is not imported (lt3d from {check}); is PYTHONPATH honoured?")
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-x", "-rf", "-p", "no:cacheprovider", *tests],
        cwd=copy,
        env=env,
        capture_output=True,
        text=True,
    )
    lines = [ln.strip() for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
    failed = [ln.split(" - ")[0].removeprefix("FAILED ") for ln in lines if ln.startswith("FAILED ")]
    totals = lines[-1].strip("= ") if lines else "no output"
    return proc.returncode, totals + (f"; first failure {failed[0]}" if failed else "")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="mutation names to run (default: all)")
    args = parser.parse_args()
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    if args.only and len(chosen) != len(args.only):
        known = ", ".join(m.name for m in MUTATIONS)
        raise SystemExit(f"unknown mutation in {args.only}; known: {known}")
    survivors = []
    with tempfile.TemporaryDirectory(prefix="lt3d-mutation-") as tmp:
        copy = Path(tmp) / "repo"
        tracked_copy(copy)
        all_tests = tuple(sorted({t for m in chosen for t in m.tests if t.startswith("tests/")}))
        start = time.perf_counter()
        code, last = run_tests(copy, all_tests)
        print(
            f"baseline (unmutated) {' '.join(all_tests)}: {'pass' if code == 0 else 'FAIL'} ({last}, "
            f"{time.perf_counter() - start:.0f} s)",
            flush=True,
        )
        if code != 0:
            print("the unmutated copy fails its tests: fix that first")
            return 1
        for m in chosen:
            source = copy / m.path
            original = source.read_text()
            if original.count(m.old) != 1:
                raise SystemExit(f"{m.name}: the text to mutate occurs {original.count(m.old)} times in {m.path}")
            source.write_text(original.replace(m.old, m.new))
            start = time.perf_counter()
            try:
                code, last = run_tests(copy, m.tests)
            finally:
                source.write_text(original)
            caught = code != 0
            if not caught:
                survivors.append(m.name)
            print(
                f"{m.name:32s} {'caught' if caught else 'SURVIVED'}  ({' '.join(m.tests)}: {last}, "
                f"{time.perf_counter() - start:.0f} s)",
                flush=True,
            )
    print(
        f"{len(chosen) - len(survivors)}/{len(chosen)} mutations caught"
        + (f"; survived: {', '.join(survivors)}" if survivors else "")
    )
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())

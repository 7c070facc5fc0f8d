"""Train and evaluate one detector preset over several seeds; report mean +- sd per group on test
(``lt3d.study.seeds``).

Usage:
    python scripts/tools/seeds.py --world WORLD --detector centerpoint --preset tiny --seeds 0,1,2 --out runs/seeds

Writes ``OUT/<detector>-<preset>/seeds.csv`` (one row per seed) and ``seeds.md`` (mean +- sd),
anew after each seed; a re-run resumes (a finished seed is read back, a cut training resumed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lt3d.study.seeds import run_seeds
from lt3d.study.steps import StudyDisplay


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", type=Path, required=True, help="a world with train and test splits (synth)")
    parser.add_argument("--detector", default="centerpoint")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads of the trainings")
    parser.add_argument("--out", type=Path, default=Path("out/seeds"))
    args = parser.parse_args()
    display = StudyDisplay(say=lambda line: print(f"$ {line}", flush=True))
    seeds = [int(s) for s in args.seeds.split(",")]
    md = run_seeds(args.world, args.detector, args.preset, seeds, args.out, args.threads, display)
    sys.stdout.write(md)


if __name__ == "__main__":
    main()

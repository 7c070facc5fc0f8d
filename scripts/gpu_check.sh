#!/usr/bin/env bash
# The GPU path's check, for a machine with CUDA (the `device` tool when one is lent); sized to finish
# in about 10 minutes on one H100. Exits non-zero on any failure or mismatch.
#
#   bash scripts/gpu_check.sh [OUT_DIR]
#
# 1. a small synthetic world (tables, LiDAR sweeps and images);
# 2. per detector, its `full` preset for a few hundred steps on CUDA, without and with --amp
#    (fp16 autocast + GradScaler), printing samples/s and peak GPU memory;
# 3. the checkpoint trained without --amp is detected on CUDA and on CPU; the two tables must
#    agree (same boxes after sorting; scores within 1e-3 absolute, centres within 1e-2 m / px):
#    CUDA convolutions are not bit-identical to CPU ones.
# Not run in this project yet (no device has been lent to a session that had this script).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-${OUT:-/tmp/lt3d-gpu-check}}"
mkdir -p "$OUT"
PY="${PYTHON:-python}"
"$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'gpu_check: CUDA is not available')"

WORLD="$OUT/world"
[ -d "$WORLD/v1.0-trainval" ] || "$PY" -m lt3d synth -o "$WORLD" --scenes 6 --samples-per-scene 20 --sweeps 10 \
    --image-scale 0.5 --seed 0 --workers 8

STEPS="${STEPS:-300}"
status=0
for det in centerpoint pointpillars fcos3d centernet2; do
  for amp in "" "--amp"; do
    run="$OUT/runs/$det${amp:+-amp}"
    rm -rf "$run"
    start=$(date +%s)
    "$PY" -m lt3d train "$det" --dataroot "$WORLD" --split train --preset full --device cuda --workers 8 \
        --epochs 1 --samples-per-epoch "$(( STEPS * 4 ))" --batch-size 4 -o "$run" $amp
    "$PY" - "$run" "$det${amp:+ --amp}" "$(( $(date +%s) - start ))" <<'PY'
import csv, sys, torch
rows = list(csv.DictReader(open(f"{sys.argv[1]}/metrics.csv")))
rate = sorted(float(r["samples_per_s"]) for r in rows)[len(rows) // 2]
print(f"gpu_check: {sys.argv[2]} full preset, {len(rows)} steps in {sys.argv[3]} s; median {rate:.1f} samples/s; "
      f"last loss {float(rows[-1]['loss']):.3f}")
PY
  done
  run="$OUT/runs/$det"
  "$PY" -m lt3d detect "$det" --checkpoint "$run/last.pt" --dataroot "$WORLD" --split val --device cuda -o "$OUT/$det-cuda.parquet"
  "$PY" -m lt3d detect "$det" --checkpoint "$run/last.pt" --dataroot "$WORLD" --split val --device cpu -o "$OUT/$det-cpu.parquet"
  "$PY" - "$OUT/$det-cuda.parquet" "$OUT/$det-cpu.parquet" "$det" <<'PY' || status=1
import sys
import numpy as np
from lt3d.tables import read_parquet
a, b = read_parquet(sys.argv[1]), read_parquet(sys.argv[2])
geo = ("x", "y", "z") if a.has("x") else ("x1", "y1", "x2", "y2")
def rows(t):
    keys = np.lexsort([t.col("score").round(3), t.col("label").astype(str), t.col("sample_token").astype(str)])
    return t.take(keys)
a, b = rows(a), rows(b)
ok = len(a) == len(b) and (a.col("label") == b.col("label")).all()
ok = ok and np.allclose(a.col("score"), b.col("score"), atol=1e-3)
ok = ok and all(np.allclose(a.col(c), b.col(c), atol=1e-2) for c in geo)
print(f"gpu_check: {sys.argv[3]} CUDA vs CPU detections: {len(a)} vs {len(b)} rows, "
      f"{'agree' if ok else 'DIFFER'} (scores 1e-3, positions 1e-2)")
sys.exit(0 if ok else 1)
PY
done
"$PY" -c "import torch; print(f'gpu_check: device {torch.cuda.get_device_name(0)}, torch {torch.__version__}')"
exit $status

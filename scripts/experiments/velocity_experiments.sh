#!/usr/bin/env bash
# The velocity-head runs of docs/notes/velocity.md, scored on val:
#   bash scripts/experiments/velocity_experiments.sh WORLD OUT
# WORLD: lt3d-fuse synth -o WORLD --splits 32,8,8 --seed 0 --sweeps 10 --image-scale 0.25
# Each run: train CenterPoint tiny (seed 0) with the override, the head's speeds at GT centres
# (scripts/experiments/velocity_diag.py), detect on val, eval --no-plots; then the linear probe.
set -euo pipefail
WORLD=$1; OUT=$2; mkdir -p "$OUT"
[ -d "$OUT/gt_val" ] || lt3d-fuse gt --dataroot "$WORLD" --split val -o "$OUT/gt_val"
run() {
    name=$1; shift
    lt3d-fuse train centerpoint --dataroot "$WORLD" --split train --preset tiny --seed 0 -o "$OUT/$name" "$@"
    python scripts/experiments/velocity_diag.py --world "$WORLD" --version v1.0-trainval --checkpoint "$OUT/$name/last.pt" \
        --split train --split val
    lt3d-fuse detect centerpoint --checkpoint "$OUT/$name/last.pt" --dataroot "$WORLD" --split val -o "$OUT/$name/val.parquet"
    lt3d-fuse eval --gt "$OUT/gt_val" --pred "$OUT/$name/val.parquet" -o "$OUT/$name/eval_val" --no-plots -q
}
run time_bins_3_sweeps --set 'backbone.time_bin_edges_s=[0.025]'
run time_bins_10_sweeps --set train.nsweeps=10 --set 'backbone.time_bin_edges_s=[0.025,0.225]'
run velocity_gate --set velocity_gate_mps=0.5
python scripts/experiments/velocity_probe.py --world "$WORLD" --checkpoint "$OUT/time_bins_3_sweeps/last.pt"

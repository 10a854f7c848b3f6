#!/usr/bin/env bash
# QR-D3QN against D3QN on the small task (the `fast` preset, 30000 steps), training seeds 0, 1 and 2,
# each pair evaluated on the same 200 held-out small worlds with the paper's 6000-step rounds budget;
# and both algorithms' learning curves for seed 0 (every checkpoint on 100 held-out worlds).
# Writes the eval reports and curves here and the seed-0 path plot to docs/images/paths-fast.png; the
# runs go to $RUNS (default runs/small-comparison).
# From the repository root: results/small-comparison/run.sh   (about 30 minutes on one core)
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1
BIN=${BIN:-.venv/bin}
RUNS=${RUNS:-runs/small-comparison}
HERE=results/small-comparison
mkdir -p "$RUNS"
for algo in qr-d3qn d3qn; do
    # Seed 0 keeps every checkpoint for the curve; the run is the one `qrkit train` gives for seed 0.
    [ -e "$RUNS/$algo-s0/last" ] || "$BIN/python" bench/bench_learning.py --algo "$algo" --seed 0 \
        --out "$RUNS/$algo-s0" | tee "$HERE/curve-$algo.txt"
done
for seed in 1 2; do
    for algo in qr-d3qn d3qn; do
        run="$RUNS/$algo-s$seed"
        [ -e "$run/config.json" ] && resume=--resume || resume=
        "$BIN/qrkit" train --out "$run" --preset fast --algo "$algo" --seed "$seed" $resume
    done
done
for seed in 0 1 2; do
    plot=()
    [ "$seed" = 0 ] && plot=(--plot docs/images/paths-fast.png)
    "$BIN/qrkit" eval "$RUNS/d3qn-s$seed" "$RUNS/qr-d3qn-s$seed" scripted random --preset small --episodes 200 \
        --seed 1000 --step-budget 6000 --out "$HERE/seed$seed.json" "${plot[@]}" | tee "$HERE/seed$seed.txt"
done

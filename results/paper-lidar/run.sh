#!/usr/bin/env bash
# The paper-lidar preset (the paper's task, reward and Table III, from lidar and goal), training seed 0:
# train, the learning curve (every checkpoint greedy on 200 held-out paper worlds), the final agent
# against scripted and random with the paper's 6000-step rounds budget, and its weights.
# From the repository root: results/paper-lidar/run.sh   (about an hour on this 2-core CPU)
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1
BIN=${BIN:-.venv/bin}
RUN=${RUN:-runs/paper-lidar-s0}
HERE=results/paper-lidar
[ -e "$RUN/config.json" ] && resume=--resume || resume=
/usr/bin/time -f "train wall time: %e s" "$BIN/qrkit" train --out "$RUN" --preset paper-lidar --seed 0 $resume
"$BIN/python" bench/bench_learning.py --run "$RUN" --episodes 200 --workers 2 | tee "$HERE/curve-seed0.txt"
"$BIN/qrkit" eval "$RUN" scripted random --episodes 200 --seed 1000 --step-budget 6000 --workers 2 \
    --out "$HERE/eval-seed0.json" | tee "$HERE/eval-seed0.txt"
"$BIN/qrkit" export-weights "$RUN" --out "$HERE/weights-seed0.pt" --overwrite

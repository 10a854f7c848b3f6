#!/bin/sh
# Every late checkpoint of the paper-camera comparison's finished cells on 120 validation worlds (eval seed
# 5000, a stream apart from the 200 test worlds of seed 1000), 0.05-greedy, rounds within 6000 steps.
# RUNS is the sweep folder's cells/ (`qrkit sweep run examples/sweeps/paper-camera-comparison.yaml --out DIR`
# keeps every 25000-step checkpoint there); the checkpoints themselves are not committed (290 MB each).
# The cells are those given after RUNS, or every cell evaluated here so far.
#   sh results/paper-camera/validation/run.sh DIR/cells [CELL ...]
set -e
RUNS=${1:?"give the sweep folder's cells/"}
shift
here=$(dirname "$0")
cells=${*:-qr-d3qn-seed0 d3qn-seed0 d3qn-seed1 qr-d3qn-seed1 d3qn-seed2}
for cell in $cells; do
  d=$RUNS/$cell/run/checkpoints
  qrkit eval $(ls $d/step_0002[5-9]*.pt $d/step_0003*.pt $d/step_0004*.pt) \
    --episodes 120 --seed 5000 --step-budget 6000 --epsilon 0.05 --workers 2 > "$here/$cell.txt"
done

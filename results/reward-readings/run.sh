#!/usr/bin/env bash
# Regenerates the reward-readings table of docs/paper-mapping.md: every reading here, on the same
# 50 held-out paper worlds. Run from the repository root: results/reward-readings/run.sh
set -euo pipefail
cd "$(dirname "$0")"
QRKIT=${QRKIT:-../../.venv/bin/qrkit}
for config in *.yaml; do
    name=${config%.yaml}
    "$QRKIT" reward-audit --config "$config" --episodes 50 --seed 1000 --out "$name.json" | tee "$name.txt"
done

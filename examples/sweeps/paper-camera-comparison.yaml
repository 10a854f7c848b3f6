# The paper's comparison on the paper's own configuration (issue 23, part 4): D3QN against QR-D3QN with the
# camera + lidar network read so that it learns (the `paper` preset), 5 training seeds each,
# every 25000-step checkpoint on 30 held-out paper worlds for the curves, the final agents on 200 with the
# paper's 6000-step rounds budget, evaluated 0.05-greedy (docs/paper-mapping.md, "Evaluation protocol").
# The first three cells trained on one torch thread each, two side by side (about 2.5 hours a cell on this
# 2-core CPU, more with the sessions' pauses), on a machine that stayed from session to session. The others
# train on two threads, one cell at a time: about 1.5 hours, so that a cell ends within a working session
# on a machine that may not come back (docs/sweeps.md, "Threads"). Rerun the same command and finished
# cells are kept.
#   qrkit sweep run examples/sweeps/paper-camera-comparison.yaml --out runs/paper-camera-comparison --workers 1
task: {preset: paper}
algorithms: [d3qn, qr-d3qn]
seeds: {start: 0, count: 5}
curve: {every: 25000, episodes: 30}
eval: {episodes: 200, seed: 1000, step_budget: 6000, epsilon: 0.05, baselines: [scripted]}
threads: {default: 2, d3qn-seed0: 1, d3qn-seed1: 1, qr-d3qn-seed0: 1}

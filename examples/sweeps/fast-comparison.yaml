# The paper's comparison, D3QN against QR-D3QN, on the small task: the `fast` preset (the 10 m world
# from lidar), 10 training seeds each, every checkpoint on 100 held-out worlds for the learning curves,
# the final agents on 200 held-out worlds with the paper's 6000-step rounds budget.
# About 85 minutes with --workers 2 on the 2-core CPU; results/fast-comparison/ holds its outputs.
#   qrkit sweep run examples/sweeps/fast-comparison.yaml --out runs/fast-comparison --workers 2
task: {preset: fast}
algorithms: [d3qn, qr-d3qn]
seeds: {start: 0, count: 10}
curve: {every: 5000, episodes: 100}
eval: {episodes: 200, seed: 1000, step_budget: 6000, baselines: [scripted]}

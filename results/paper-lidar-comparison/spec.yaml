# The paper's comparison on the paper's own task: the `paper-lidar` preset (the 30 m world, Table II's
# reward, Table III, from lidar and goal with a small net), D3QN against QR-D3QN, 5 training seeds each;
# every checkpoint (each 43500 steps) on 100 held-out paper worlds for the learning curves, the final
# agents on 200 with the paper's 6000-step rounds budget. About an hour per cell on one core of the
# 2-core CPU; results/paper-lidar-comparison/ holds its outputs (cells accumulate over sessions).
#   qrkit sweep run examples/sweeps/paper-lidar-comparison.yaml --out runs/paper-lidar-comparison --workers 2
# Its cells ran when the paper task's camera saw 15 m, not 45: the override keeps the spec they ran with (the
# lidar agents do not see the camera, so the far plane changes none of their numbers).
task:
  preset: paper-lidar
  overrides: {sim: {camera: {far: 15.0}}}
algorithms: [d3qn, qr-d3qn]
seeds: {start: 0, count: 5}
curve: {every: 43500, episodes: 100}
eval: {episodes: 200, seed: 1000, step_budget: 6000, baselines: [scripted]}

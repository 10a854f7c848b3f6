# The camera + lidar network on the small world, Adam's epsilon (issue 23's ablation ladder, one more row):
# without the projection, does sb3-contrib's QRDQN epsilon (0.01 / batch: 0.01 / 32) instead of torch's 1e-8
# let the spliced net learn? A larger epsilon caps Adam's step where a gradient's second moment is small. The
# `tf4` row is camera-ladder-small.yaml's (the same config, seeds, curve and evaluation): take its cells from
# the committed folder with --reuse instead of training them again (docs/sweeps.md).
# About 15 minutes a cell on one core of this 2-core CPU.
#   qrkit sweep run examples/sweeps/camera-ladder-small-adam.yaml --out runs/camera-ladder-small-adam \
#     --workers 2 --reuse results/camera-ladder-small
task:
  preset: fast
  overrides:
    agent: {observation: camera+lidar, train_freq: 4, target_update: 2000}
algorithms:
  tf4: {agent: {algo: qr-d3qn}}
  tf4-adam-eps: {agent: {algo: qr-d3qn, adam_eps: 0.0003125}}
seeds: [0, 1, 2]
curve: {every: 10000, episodes: 50}
eval: {episodes: 100, seed: 1000, epsilon: 0.05, baselines: [scripted]}

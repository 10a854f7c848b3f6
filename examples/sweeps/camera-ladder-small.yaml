# The camera + lidar network on the small world (issue 23's ablation ladder): the `fast` preset's settings
# with the paper's sensors, one change per row. `tf4` is one update every 4 env steps and a target copy every
# 2000 env steps (500 updates, as `fast`'s 500-step period at train_freq 1); the camera + lidar net at
# train_freq 1 diverges on this task (docs/paper-mapping.md). Evaluated 0.05-greedy (the stated protocol;
# greedy beside it in results/camera-ladder-small/), on 100 held-out worlds.
# About 15 minutes a cell on one core of this 2-core CPU beside another training.
#   qrkit sweep run examples/sweeps/camera-ladder-small.yaml --out runs/camera-ladder-small --workers 2
task:
  preset: fast
  overrides:
    agent: {observation: camera+lidar, train_freq: 4, target_update: 2000}
algorithms:
  tf4: {agent: {algo: qr-d3qn}}
  tf4-proj64: {agent: {algo: qr-d3qn, camera_projection: 64}}   # conv features → Linear → LayerNorm → tanh, 64 wide
seeds: [0, 1, 2]
curve: {every: 10000, episodes: 50}
eval: {episodes: 100, seed: 1000, epsilon: 0.05, baselines: [scripted]}

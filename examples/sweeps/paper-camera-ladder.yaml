# Which of the `paper` preset's changes the paper world needs (issue 23, part 3, confirmed on the
# paper world): the preset with one of its changes taken back per row, against the preset itself. The
# third change, the camera's far plane, is part of the task, so its row is paper-camera-far15.yaml.
#   qr-d3qn   the preset: the projection, train_freq 4 with the target every 3200 env steps, far plane 45 m
#   tf1       Table III's update schedule as written: an update every env step, the target every 800
#             (about 4x the updates: about 4x slower)
#   noproj    without the projection: the 2304 conv features spliced as they are
# Its qr-d3qn cells are the comparison's (the same config, seeds, curve and evaluation): take them with
# --reuse instead of training them again (docs/sweeps.md); `threads` gives them the comparison's threads,
# and every other cell two, so that a noproj cell ends within a session (about 1.5 hours on this 2-core CPU;
# a tf1 cell about 4x that).
#   qrkit sweep run examples/sweeps/paper-camera-ladder.yaml --out runs/paper-camera-ladder --workers 1 \
#     --reuse runs/paper-camera-comparison
task: {preset: paper}
algorithms:
  qr-d3qn: {agent: {algo: qr-d3qn}}
  tf1: {agent: {algo: qr-d3qn, train_freq: 1, target_update: 800}}
  noproj: {agent: {algo: qr-d3qn, camera_projection: 0}}
seeds: [0, 1, 2]
curve: {every: 25000, episodes: 30}
eval: {episodes: 200, seed: 1000, step_budget: 6000, epsilon: 0.05, baselines: [scripted]}
threads: {default: 2, qr-d3qn-seed0: 1}

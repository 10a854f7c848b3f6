# The `paper` preset with the camera's far plane back at 15 m, where the goal (at least 20 m away)
# is unseen at every reset: the ladder's third row (paper-camera-ladder.yaml has the other two). A sweep
# keeps one task, and the far plane is part of it, so this row is a sweep of its own; compare it with the
# ladder's qr-d3qn row (the same seeds and evaluation worlds). Two torch threads a cell: about 1.5 hours.
#   qrkit sweep run examples/sweeps/paper-camera-far15.yaml --out runs/paper-camera-far15 --workers 1
task:
  preset: paper
  overrides: {sim: {camera: {far: 15.0}}}
algorithms: [qr-d3qn]
seeds: [0, 1, 2]
curve: {every: 25000, episodes: 30}
eval: {episodes: 200, seed: 1000, step_budget: 6000, epsilon: 0.05, baselines: [scripted]}
threads: 2

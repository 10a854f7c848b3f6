# A sweep that finishes in about a minute on 2 cores: the tests and the README's quick start use it.
#   qrkit sweep run examples/sweeps/smoke.yaml --out runs/smoke --workers 2
#   qrkit sweep report runs/smoke
task:
  preset: fast                # the small world from lidar (qrkit train --preset fast) ...
  overrides:                  # ... learning from step 100, so that 500 steps make some updates
    agent: {learning_starts: 100}
steps: 500                    # instead of the preset's 30000: a smoke test, not an experiment
algorithms: [d3qn, qr-d3qn]   # the first is the baseline every other is compared with
seeds: [0, 1]
curve: {every: 250, episodes: 3}
eval: {episodes: 5, seed: 1000, step_budget: 300, baselines: [scripted]}

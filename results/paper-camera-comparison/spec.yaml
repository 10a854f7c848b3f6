# The paper's comparison on the paper's own configuration (issue 23, part 4): D3QN against QR-D3QN with the
# camera + lidar network read so that it learns (the `paper-camera` preset), 5 training seeds each,
# every 25000-step checkpoint on 30 held-out paper worlds for the curves, the final agents on 200 with the
# paper's 6000-step rounds budget, evaluated 0.05-greedy (docs/paper-mapping.md, "Evaluation protocol").
# A cell trains for about 2.5 hours on one core of this 2-core CPU (about 50 env steps/s beside another
# training); the sweep grows over sessions: rerun the same command and finished cells are kept.
#   qrkit sweep run examples/sweeps/paper-camera-comparison.yaml --out runs/paper-camera-comparison --workers 2
task: {preset: paper-camera}
algorithms: [d3qn, qr-d3qn]
seeds: {start: 0, count: 5}
curve: {every: 25000, episodes: 30}
eval: {episodes: 200, seed: 1000, step_budget: 6000, epsilon: 0.05, baselines: [scripted]}

"""Training runs: the config and presets, the loop, the run folder, checkpoints, replay prefill."""

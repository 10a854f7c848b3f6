"""Registers qrkit's environments with Gymnasium (called on `import qrkit`)."""

import gymnasium as gym

ENV_ID = "qrkit/Nav-v0"


def register_envs() -> None:
    if ENV_ID not in gym.registry:
        # The env enforces its own step limit (episode.max_steps) and reports it as truncation.
        gym.register(id=ENV_ID, entry_point="qrkit.sim.env:NavEnv", disable_env_checker=False)

"""Registers qrkit's environments with Gymnasium on `import qrkit`, without loading the simulator: the entry
point is a string, so the world, the sensors and PyBullet load only when an env is made."""

import gymnasium as gym

ENV_ID = "qrkit/Nav-v0"
MAX_EPISODE_STEPS = 400
"""The paper preset's episode.max_steps (`qrkit.config.EpisodeConfig`'s default; tests/test_env.py checks it),
stated here so that registering needs no config."""


def register_envs() -> None:
    if ENV_ID not in gym.registry:
        # The env truncates at its own config's episode.max_steps; the spec states the default (the
        # paper preset's) so that tools reading it see the limit. A config with a longer limit needs
        # gym.make(..., max_episode_steps=N) too, or Gymnasium's TimeLimit cuts first.
        gym.register(id=ENV_ID, entry_point="qrkit.sim.env:NavEnv", disable_env_checker=False,
                     max_episode_steps=MAX_EPISODE_STEPS)

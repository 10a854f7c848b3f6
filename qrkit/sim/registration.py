"""Registers qrkit's environments with Gymnasium (called on `import qrkit`)."""

import gymnasium as gym

from qrkit.config import EpisodeConfig

ENV_ID = "qrkit/Nav-v0"


def register_envs() -> None:
    if ENV_ID not in gym.registry:
        # The env truncates at its own config's episode.max_steps; the spec states the default (the
        # paper preset's) so that tools reading it see the limit. A config with a longer limit needs
        # gym.make(..., max_episode_steps=N) too, or Gymnasium's TimeLimit cuts first.
        gym.register(id=ENV_ID, entry_point="qrkit.sim.env:NavEnv", disable_env_checker=False,
                     max_episode_steps=EpisodeConfig().max_steps)

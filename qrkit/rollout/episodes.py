"""One episode driven to its end and measured, optionally recorded into a dataset (with the quantiles
behind an agent's actions): what `qrkit eval`, `qrkit record` and the tests drive episodes with."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from qrkit.config import SimConfig
from qrkit.log.recorder import DatasetAppender, EpisodeFile
from qrkit.rollout.metrics import EpisodeResult, is_loop, shortest_path_length
from qrkit.rollout.policies import Policy
from qrkit.sim import NavEnv


def start_episode(env: NavEnv, policy: Policy, seed: int) -> dict[str, np.ndarray]:
    """Reset env and policy for the world of `seed`; returns the first observation."""
    observation, _ = env.reset(seed=seed)
    policy.reset(seed)
    return observation


def drive(env: NavEnv, policy: Policy, observation: dict[str, np.ndarray], seed: int, episode: int = 0,
          log: EpisodeFile | None = None) -> EpisodeResult:
    """Run a started episode to its end, logging every step (and the quantiles behind each action
    when the policy has them) to `log` if given."""
    record, world = env.last_record, env.world
    assert record is not None and world is not None, "drive() continues an episode start_episode() began"
    poses, actions, episode_return = [record.pose], [], 0.0
    quantile_log = log if log is not None and log.quantiles and policy.distributional else None
    if log is not None:
        log.write(record)
    while not (record.terminated or record.truncated):
        if quantile_log is not None:
            action, z = policy.decide(observation)
            assert z is not None  # a distributional policy's
            quantile_log.write_quantiles(record.step, record.sim_time_ns, z, action)
        else:
            action = policy.act(observation)
        actions.append(action)
        observation, reward, *_ = env.step(action)
        record = env.last_record
        assert record is not None  # step() sets it
        episode_return += reward
        poses.append(record.pose)
        if log is not None:
            log.write(record)
    assert record.outcome is not None  # the episode has ended
    straight, path = world.start_goal_distance, np.stack(poses)
    return EpisodeResult(
        episode=episode,
        seed=seed,
        outcome=record.outcome,
        steps=record.step,
        episode_return=episode_return,
        path_length=record.path_length,
        straight_line_distance=straight,
        shortest_path_length=shortest_path_length(straight, env.config.reward.goal_distance),
        path=path,
        loop=is_loop(record.outcome, actions, path),
    )


def open_recording(root: str | Path, config: SimConfig, policy: Policy, recording: dict[str, Any],
                   stamp: dict[str, str], *, resume: bool, overwrite: bool,
                   episode_seed: Callable[[int], int] | None = None) -> DatasetAppender:
    """The dataset a policy's episodes are recorded into; agents' datasets carry /qrkit/quantiles,
    the distributions behind their actions."""
    if policy.sha256 is not None:
        recording = {**recording, "policy_sha256": policy.sha256}
    return DatasetAppender(root, config, recording, stamp, resume=resume, overwrite=overwrite,
                           quantiles=policy.distributional, episode_seed=episode_seed)


def run_episode(env: NavEnv, policy: Policy, seed: int, episode: int = 0) -> EpisodeResult:
    """One episode of `policy` on the world of `seed`, to its end."""
    return drive(env, policy, start_episode(env, policy, seed), seed, episode)

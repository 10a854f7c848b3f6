"""The target cache: rows looked up by s′ serial, passes only for the rest, cleared on sync, part of the state."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from qrkit.agents.agent import Agent, build_replay
from qrkit.agents.target_cache import TargetCache
from qrkit.train.config import train_preset


def rows_of(serials: torch.Tensor) -> torch.Tensor:
    """A stand-in target pass: row k is filled with serial k."""
    return serials.to(torch.float32)[:, None, None].expand(-1, 2, 3).clone()


def test_only_the_missing_rows_are_computed_in_batch_order():
    cache, asked = TargetCache(limit=100), []

    def compute_for(serials):
        def compute(positions):
            asked.append(positions.tolist())
            return rows_of(torch.from_numpy(serials)[positions])
        return compute

    first = np.array([5, 7, 9])
    torch.testing.assert_close(cache.rows(first, compute_for(first)), rows_of(torch.from_numpy(first)))
    second = np.array([7, 11, 5, 13, 11])  # two cached, three new (one drawn twice)
    torch.testing.assert_close(cache.rows(second, compute_for(second)), rows_of(torch.from_numpy(second)))
    assert asked == [[0, 1, 2], [1, 3, 4]]
    assert (cache.lookups, cache.hits, len(cache)) == (8, 2, 5)
    cache.clear()
    cache.rows(first, compute_for(first))
    assert asked[-1] == [0, 1, 2]  # cleared: computed again


def test_the_limit_bounds_what_is_kept():
    cache = TargetCache(limit=2)
    serials = np.array([1, 2, 3, 4])
    cache.rows(serials, lambda positions: rows_of(torch.from_numpy(serials)[positions]))
    assert len(cache) == 2
    assert len(TargetCache(limit=0).rows(serials, lambda p: rows_of(torch.from_numpy(serials)[p]))) == 4
    with pytest.raises(ValueError):
        TargetCache(limit=-1)


def observation(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A random camera frame (a stack of one: the replay keeps the newest), scan and goal, drawn in that order."""
    return {"image": rng.integers(0, 256, (1, 80, 80), dtype=np.uint8),
            "scan": rng.uniform(0.1, 10, 180).astype(np.float32), "goal": rng.uniform(-3, 3, 2).astype(np.float32)}


def camera_agent(seed: int = 0):
    """The paper agent (camera + lidar, double, dueling, PER) on a small replay of synthetic episodes."""
    config = train_preset("paper").agent
    config.replay_size, config.target_update = 60, 1000
    sim = train_preset("paper").sim
    agent = Agent(config, sim, seed=seed)
    replay = build_replay(config, sim, seed=seed)
    rng = np.random.default_rng(seed)
    for length, terminal in ((9, True), (14, False), (6, True), (11, True), (20, False)):
        replay.start_episode(observation(rng))
        for t in range(length):
            action, reward = int(rng.integers(11)), float(rng.standard_normal())
            replay.add(action, reward, observation(rng), terminated=terminal and t == length - 1)
    return agent, replay


def learn(agent, replay, updates: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(updates):
        batch = replay.sample(32, beta=0.4, rng=rng)
        priorities = agent.update(batch, gamma=0.99).priorities
        replay.update_priorities(batch.indices, priorities)


def test_cached_rows_are_what_the_target_network_gives_and_sync_clears_them():
    agent, replay = camera_agent()
    learn(agent, replay, 6, seed=1)  # the online net moves on; the target net and its rows do not
    assert 0 < len(agent.target_cache) <= len(replay) and agent.target_cache.hits > 0
    batch = replay.sample(32, beta=0.4, rng=np.random.default_rng(2))
    observation = agent._tensors(batch.next_observation)
    with torch.no_grad():
        direct = agent.target(observation, agent.tau)
        cached = agent._target_next(batch.next_serial, observation)
    torch.testing.assert_close(cached, direct, rtol=1e-5, atol=1e-6)
    agent.sync_target()
    assert len(agent.target_cache) == 0


def test_the_cache_travels_with_the_agent_state(weights_digest):
    agent, replay = camera_agent()
    learn(agent, replay, 4, seed=1)
    assert len(agent.target_cache) > 0
    state, replay_state = copy.deepcopy((agent.state_dict(), replay.state_dict()))  # as a checkpoint holds them
    resumed, resumed_replay = camera_agent()
    resumed.load_state_dict(state)
    resumed_replay.load_state_dict(replay_state)
    assert len(resumed.target_cache) == len(agent.target_cache)
    learn(agent, replay, 4, seed=7)
    learn(resumed, resumed_replay, 4, seed=7)
    assert weights_digest(resumed.online.state_dict()) == weights_digest(agent.online.state_dict())

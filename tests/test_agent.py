"""The agent: every algorithm switch builds and learns a trivial task; training is deterministic."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from qrkit import kernels
from qrkit.agents.agent import Agent, build_replay
from qrkit.agents.config import ALGORITHMS
from qrkit.errors import ConfigError
from qrkit.train.config import train_preset

BEST = 3  # the one rewarding action of the bandit below


def bandit_agent(algo: str, per: bool, seed: int = 0, precision: str = "float32", observation: str = "lidar"):
    """A one-step task: from a fixed observation, action BEST pays 1, every other 0, then the episode ends."""
    config = train_preset("fast")
    config.agent.algo, config.agent.per, config.agent.precision = algo, per, precision
    config.agent.observation = observation
    config.agent.learning_rate = 3e-3
    agent = Agent(config.agent, config.sim, seed=seed)
    replay = build_replay(config.agent, config.sim, seed=seed)
    rng = np.random.default_rng(seed)
    scan, goal = np.full(180, 5.0, np.float32), np.array([3.0, 0.0], np.float32)
    observation = {"scan": scan, "goal": goal}
    if "camera" in config.agent.sensors:
        frame = np.random.default_rng(99).integers(0, 256, (80, 80), dtype=np.uint8)
        observation["image"] = np.repeat(frame[None], config.sim.camera.frame_stack, axis=0)
    for _ in range(300):
        action = int(rng.integers(11))
        replay.start_episode(observation)
        replay.add(action, float(action == BEST), observation, terminated=True)
    return agent, replay, observation, config.agent


def learn(agent, replay, updates: int = 150) -> None:
    for step in range(updates):
        batch = replay.sample(32, beta=0.4 + 0.6 * step / updates)
        priorities = agent.update(batch, gamma=0.99).priorities
        replay.update_priorities(batch.indices, priorities)


@pytest.mark.parametrize("algo", list(ALGORITHMS))
@pytest.mark.parametrize("per", [True, False])
def test_every_variant_learns_a_bandit(algo, per):
    agent, replay, observation, config = bandit_agent(algo, per)
    learn(agent, replay)
    z = agent.quantiles(observation)
    assert z.shape == (11, config.effective_quantiles)
    assert agent.act(observation, epsilon=0.0, rng=np.random.default_rng(0)) == BEST
    assert z.mean(-1)[BEST] == pytest.approx(1.0, abs=0.25)


def test_update_reports_the_mean_q_of_the_actions_taken():
    agent, replay, observation, _ = bandit_agent("qr-d3qn", False)
    learn(agent, replay)
    batch = replay.sample(32, beta=1.0)
    q = agent.quantiles(observation).mean(-1)  # every row of the bandit has this observation
    expected = float(q[batch.action].mean())
    assert expected != pytest.approx(float(q.mean()), rel=1e-2)  # the taken actions', not every action's
    assert agent.update(batch, gamma=0.99).q_mean == pytest.approx(expected, rel=1e-5)


def test_same_seed_same_weights_other_seed_other_weights(weights_digest):
    hashes = []
    for seed in (5, 5, 6):
        agent, replay, _, _ = bandit_agent("qr-d3qn", True, seed=seed)
        for _ in range(20):
            batch = replay.sample(32, beta=0.4)
            priorities = agent.update(batch, gamma=0.99).priorities
            replay.update_priorities(batch.indices, priorities)
        hashes.append(weights_digest(agent.online.state_dict()))
    assert hashes[0] == hashes[1] != hashes[2]


def test_target_network_follows_only_on_sync(weights_digest):
    agent, replay, _, _ = bandit_agent("qr-d3qn", False)
    before = weights_digest(agent.online.state_dict())
    agent.update(replay.sample(32, beta=1.0), gamma=0.99)
    assert weights_digest(agent.online.state_dict()) != before
    target = {k: v.clone() for k, v in agent.target.state_dict().items()}
    assert any((target[k] != v).any() for k, v in agent.online.state_dict().items())
    agent.sync_target()
    assert all((agent.target.state_dict()[k] == v).all() for k, v in agent.online.state_dict().items())


def test_epsilon_one_explores_uniformly():
    agent, _, observation, _ = bandit_agent("qr-d3qn", False)
    rng = np.random.default_rng(0)
    counts = np.bincount([agent.act(observation, 1.0, rng) for _ in range(2200)], minlength=11)
    assert counts.min() > 140  # ~200 each


def test_camera_only_agent_tells_scenes_apart_by_the_camera_alone():
    # Two scenes that differ only in the camera frame, each with its own rewarding action: a camera-only
    # agent can learn both only through its conv branch (the scan and goal are the same in both).
    config = train_preset("fast")
    config.agent.algo, config.agent.observation, config.agent.learning_rate = "qr-d3qn", "camera", 1e-3
    agent, replay = Agent(config.agent, config.sim, seed=0), build_replay(config.agent, config.sim, seed=0)
    assert agent.online.sensors == ("camera", "goal") and agent.online.keys == ("image", "goal")
    assert list(replay.observations) == ["image", "goal"] and replay.observations["image"].stacked
    frames = np.random.default_rng(5).integers(0, 256, (2, 80, 80), dtype=np.uint8)
    best = (3, 7)
    scan, goal, rng = np.full(180, 5.0, np.float32), np.array([3.0, 0.0], np.float32), np.random.default_rng(0)
    for episode in range(400):
        scene, action = episode % 2, int(rng.integers(11))
        seen = {"image": frames[scene][None], "scan": scan, "goal": goal}
        replay.start_episode(seen)
        replay.add(action, float(action == best[scene]), seen, terminated=True)
    learn(agent, replay, 120)
    for scene in (0, 1):
        seen = {"image": np.repeat(frames[scene][None], 4, axis=0), "scan": scan, "goal": goal}
        assert agent.act(seen, epsilon=0.0, rng=rng) == best[scene]


BF16_CPU = bool({"avx512_bf16", "amx_bf16"} & set(kernels.cpu()["flags"]))


@pytest.mark.skipif(not BF16_CPU, reason="bfloat16 on a CPU needs AVX512-BF16 or AMX")
@pytest.mark.parametrize("observation", ["lidar", "camera+lidar"])
def test_bfloat16_learns_the_bandit_and_is_deterministic(observation, weights_digest):
    hashes = []
    for _ in range(2):
        agent, replay, seen, config = bandit_agent("qr-d3qn", True, precision="bfloat16", observation=observation)
        learn(agent, replay, 100 if observation == "lidar" else 60)
        hashes.append(weights_digest(agent.online.state_dict()))
        z = agent.quantiles(seen)
        assert z.dtype == np.float32 and z.shape == (11, config.quantiles)
        assert agent.act(seen, epsilon=0.0, rng=np.random.default_rng(0)) == BEST
    assert hashes[0] == hashes[1]
    assert {t.dtype for t in agent.online.state_dict().values()} == {torch.float32}  # weights stay float32


def test_bfloat16_is_refused_in_one_line_where_the_cpu_lacks_it(monkeypatch):
    # oneDNN has no bfloat16 LSTM on such a CPU: without the check its primitive error is a traceback.
    monkeypatch.setattr(kernels, "cpu", lambda: {"model": "an AVX2 CPU", "flags": ["avx", "avx2", "fma"]})
    config = train_preset("fast")
    config.agent.precision = "bfloat16"
    with pytest.raises(kernels.KernelError, match="bfloat16 needs a CPU with AVX512-BF16 or AMX; this one"):
        Agent(config.validate().agent, config.sim)


def test_an_unknown_precision_is_refused():
    config = train_preset("fast")
    config.agent.precision = "float16"
    with pytest.raises(ConfigError, match="agent.precision"):
        config.validate()

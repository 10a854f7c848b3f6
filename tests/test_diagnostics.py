"""The instruments: Q against the return bound, feature norms, dead units and swap sensitivity, in the
training log, `qrkit info RUN` and `qrkit probe`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from digests import synthetic_replay
from qrkit.agents.agent import Agent, build_replay
from qrkit.agents.checkpoint import last_checkpoint
from qrkit.agents.diagnostics import ReturnBound, network_health, swap_sensitivity
from qrkit.agents.losses import quantile_midpoints
from qrkit.config import preset
from qrkit.train.config import train_preset
from qrkit.train.loop import train
from qrkit.train.probe import probe_checkpoint
from qrkit_cli.main import cli


def camera_lidar_agent():
    config = train_preset("fast")
    config.agent.observation = "camera+lidar"
    config.validate()
    agent = Agent(config.agent, config.sim, seed=0)
    replay = build_replay(config.agent, config.sim, seed=0)
    synthetic_replay(replay, np.random.default_rng(1))
    return agent, replay, config


def inflate(agent: Agent, value: float = 1000.0) -> None:
    """Every Q a large constant: the value stream's output bias, nothing else that reaches Z."""
    with torch.no_grad():
        agent.online.value_head[-1].bias.fill_(value)


def test_the_bound_is_the_goal_reward_plus_the_progress_over_the_diagonal():
    assert ReturnBound.of(preset("small")).task_max == pytest.approx(20 + 0.1 * 10 * math.sqrt(2))  # 21.4
    assert ReturnBound.of(preset("paper")).task_max == pytest.approx(20 + 0.1 * 30 * math.sqrt(2))  # 24.2
    bound = ReturnBound.of(preset("small"))
    assert bound.at(torch.tensor([0.0, 5.0, 99.0])).tolist() == pytest.approx([20.0, 20.5, bound.task_max])
    paid = preset("small")
    paid.reward.obstacle_penalty = 1.0  # a positive "penalty" pays every step: no such bound
    assert ReturnBound.of(paid) is None


def test_an_update_counts_the_rows_whose_q_is_out_of_bounds():
    agent, replay, _ = camera_lidar_agent()
    batch = replay.sample(32, beta=0.4)
    assert agent.update(batch, gamma=0.99).q_above < 32  # a fresh net's Q is near 0
    inflate(agent)
    assert agent.update(replay.sample(32, beta=0.4), gamma=0.99).q_above == 32


def test_network_health_sees_features_and_dead_units():
    agent, replay, _ = camera_lidar_agent()
    observation = agent._tensors(replay.sample(64, beta=0.4).observation)
    health = network_health(agent.online, observation)
    assert set(health["feature_norm"]) == {"camera", "lidar", "goal"}
    assert health["feature_norm"]["camera"] > 0 and 0 <= health["dead_units"] < 0.5
    with torch.no_grad():
        for stream in (agent.online.value_head, agent.online.advantage_head):
            stream[0].bias.fill_(-1e6)  # no input can lift a unit above 0
    assert network_health(agent.online, observation)["dead_units"] == 1.0


def test_an_input_the_network_cannot_see_steers_nothing_when_swapped():
    agent, replay, _ = camera_lidar_agent()
    observation = agent._tensors(replay.sample(128, beta=0.4).observation)
    tau = quantile_midpoints(agent.online.quantiles)
    with torch.no_grad():
        for parameter in [*agent.online.camera.parameters(), *agent.online.lidar.parameters()]:
            parameter.zero_()  # the camera's and the lidar's features are 0 for every input
        for stream in (agent.online.value_head, agent.online.advantage_head):
            stream[0].weight[:, -3:] *= 100  # the goal's 3 features, last in the splice, steer the head
    swap = swap_sensitivity(agent.online, tau, observation, np.random.default_rng(0))
    assert swap["image"] == swap["scan"] == 0.0 and swap["goal"] > 0.2 and set(swap) == {"image", "scan", "goal"}


def test_the_training_log_status_line_and_info_carry_the_instruments(tmp_path):
    config = train_preset("fast")
    config.steps, config.log_every, config.checkpoint_every = 300, 100, 300
    config.agent.learning_starts = 64
    config.validate()
    train(tmp_path / "run", config, seed=2)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    last = [row for row in rows if row["kind"] == "train"][-1]
    assert last["q_bound"] == pytest.approx(ReturnBound.of(preset("small")).task_max)
    assert 0 <= last["q_above_bound"] <= 1 and 0 <= last["dead_units"] <= 1
    assert set(last["feature_norm"]) == {"lidar", "goal"}
    info = CliRunner().invoke(cli, ["info", str(tmp_path / "run")])
    assert info.exit_code == 0
    assert "of rows above the bound 21.4" in info.output and "|features| goal " in info.output


def test_probe_reports_a_network_out_of_bounds(tmp_path):
    config = train_preset("fast")
    config.steps, config.checkpoint_every = 200, 200
    config.agent.learning_starts = 64
    config.validate()
    trained = train(tmp_path / "run", config, seed=2)
    checkpoint = last_checkpoint(tmp_path / "run")
    healthy = probe_checkpoint(checkpoint, states=64)
    assert healthy.q_above_bound < 0.5 and healthy.source == "replay" and healthy.states == 64
    assert set(healthy.swap) == {"scan", "goal"}
    payload = torch.load(checkpoint, weights_only=True)
    inflate(trained.agent)
    payload["agent"] = trained.agent.state_dict()
    torch.save(payload, checkpoint)
    assert probe_checkpoint(checkpoint, states=64).q_above_bound == 1.0
    result = CliRunner().invoke(cli, ["probe", str(tmp_path / "run"), "--states", "64"])
    assert result.exit_code == 0, result.output
    assert "100% of them above the largest return the reward allows" in result.output
    weights = tmp_path / "weights.pt"
    assert CliRunner().invoke(cli, ["export-weights", str(tmp_path / "run"), "--out", str(weights)]).exit_code == 0
    refused = CliRunner().invoke(cli, ["probe", str(weights)])
    assert refused.exit_code == 2 and "no replay to draw states from; give --dataset" in refused.output

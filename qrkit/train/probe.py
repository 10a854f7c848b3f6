"""`qrkit probe`: a checkpoint's instruments (`qrkit.agents.diagnostics`) on states from its own replay or a
dataset: Q against the return bound, feature norms, dead units, and how often each input steers the greedy
action when swapped between states."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from qrkit.agents.agent import Agent, build_replay
from qrkit.agents.checkpoint import CheckpointError, check_tensors
from qrkit.agents.config import AGENT_LIMITS
from qrkit.agents.diagnostics import ReturnBound, network_health, swap_sensitivity
from qrkit.agents.losses import chosen, quantile_midpoints
from qrkit.agents.replay import Batch
from qrkit.errors import QrkitError
from qrkit.numbers import is_count
from qrkit.rollout.checkpoint_policy import TrainedNetwork, load_trained_network
from qrkit.train.prefill import replay_of
from qrkit.typed import shown

MAX_STATES = 100_000


@dataclass
class ProbeReport:
    checkpoint: str
    step: int
    source: str
    """Where the states came from: "replay" (the checkpoint's own) or a dataset folder."""
    states: int
    q_mean: float
    """Mean Q(s, a) over the states, for the actions taken there."""
    q_bound: float | None
    """The largest return the reward allows from any state (`ReturnBound.task_max`); None without one."""
    q_above_bound: float | None
    """The share of states whose Q(s, a) exceeds the bound from that state."""
    feature_norm: dict[str, float]
    dead_units: float
    swap: dict[str, float]
    """Per observation key: the share of states whose greedy action changes when that key is swapped."""
    held_out: dict[str, float | None] | None = None
    """With a dataset (held-out logs) and a checkpoint that keeps its target network: the signals of
    `Agent.held_out` on those states (td_error, action_agreement, initial_value); None otherwise."""

    def to_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


def probe_checkpoint(path: str | Path, *, dataset: str | Path | None = None, states: int = 512,
                     seed: int = 0) -> ProbeReport:
    """Probe the checkpoint (or a run folder's last one) on `states` states drawn uniformly (seeded) from its
    replay, or from `dataset`'s episodes."""
    if not 2 <= states <= MAX_STATES:
        raise QrkitError(f"--states: from 2 to {MAX_STATES}, got {states}")
    trained = load_trained_network(path)
    checkpoint, sim, network = trained.path, trained.sim, trained.network
    if dataset is None and "replay" not in trained.payload:
        raise QrkitError(f"{checkpoint}: holds weights only, no replay to draw states from; give --dataset")
    if dataset is not None:  # all of its transitions
        replay = replay_of([dataset], trained.agent, sim, seed)
        source = str(dataset)
    else:
        # an offline run's replay holds its datasets, whatever agent.replay_size says
        stored = trained.payload["replay"]
        capacity = stored.get("capacity") if isinstance(stored, dict) else None
        most = AGENT_LIMITS["replay_size"][0]
        if not (isinstance(capacity, int) and is_count(capacity) and trained.agent.batch_size <= capacity <= most):
            raise CheckpointError(f"{checkpoint}: its replay's capacity {shown(capacity)} is not a replay's")
        replay = build_replay(trained.agent, sim, seed=seed, capacity=capacity)
        try:
            replay.load_state_dict(trained.payload["replay"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{checkpoint}: a replay that does not fit its config ({str(exc)[:120]})") from None
        source = "replay"
    rng = np.random.default_rng(seed)
    batch = replay.sample_uniform(states, rng)
    observation = {key: torch.from_numpy(np.ascontiguousarray(batch.observation[key])) for key in network.keys}
    tau = quantile_midpoints(network.quantiles)
    with torch.no_grad():
        z = network(observation, tau).float()  # (B, A, N)
        q = chosen(z, torch.from_numpy(batch.action)).mean(1)  # (B,) Q(s, a)
    bound = ReturnBound.of(sim)
    above = None if bound is None else float((q > bound.at(observation["goal"][:, 0])).float().mean())
    health = network_health(network, observation)
    feature_norm = health["feature_norm"]
    dead_units = health["dead_units"]
    assert isinstance(feature_norm, dict) and isinstance(dead_units, float)
    return ProbeReport(
        checkpoint=str(checkpoint), step=trained.step, source=source, states=len(batch), q_mean=float(q.mean()),
        q_bound=None if bound is None else bound.task_max, q_above_bound=above, feature_norm=feature_norm,
        dead_units=dead_units, swap=swap_sensitivity(network, tau, observation, rng),
        held_out=None if dataset is None else _held_out(trained, batch),
    )


def _held_out(trained: TrainedNetwork, batch: Batch) -> dict[str, float | None] | None:
    """`Agent.held_out` on `batch` with the checkpoint's online and target networks; None for weights alone."""
    target = trained.payload["agent"].get("target")
    if target is None:
        return None
    agent = Agent(trained.agent, trained.sim)
    check_tensors(target, agent.target.state_dict(), f"{trained.path}: its target network")
    agent.online.load_state_dict(trained.network.state_dict())
    agent.target.load_state_dict(target)
    signals = agent.held_out(batch, trained.agent.gamma)._asdict()
    return {key: value if value is None or math.isfinite(value) else None for key, value in signals.items()}

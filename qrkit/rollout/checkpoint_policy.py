"""A trained agent as a policy: greedy on the mean of its quantiles, from a checkpoint, or ε-greedy.

Greedy evaluation can lock an agent into a loop: standing still or turning in place in a static world
gives the same observation again, and the same action follows until the episode times out. A small ε
(0.05, as Mnih et al. 2015 evaluated DQN) breaks such loops; its random actions are drawn from a stream
seeded by the episode's seed, so an evaluation stays reproducible.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from qrkit.agents.agent import autocast, build_network
from qrkit.agents.checkpoint import (
    MAX_CHECKPOINT_BYTES,
    CheckpointError,
    check_tensors,
    read_checkpoint,
    trained_configs,
)
from qrkit.agents.config import AgentConfig
from qrkit.agents.losses import quantile_midpoints
from qrkit.agents.networks import QNetwork
from qrkit.config import SimConfig, check_compatible
from qrkit.files import open_regular
from qrkit.kernels import check_precision


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open_regular(path, limit=MAX_CHECKPOINT_BYTES, error=CheckpointError) as stream:
        while block := stream.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


def trained_sim_config(path: str | Path) -> SimConfig:
    """The task a checkpoint (or a run folder's last one) was trained on."""
    return trained_configs(read_checkpoint(path)[1])[0]


@dataclass
class TrainedNetwork:
    """A checkpoint's online network, loaded, in eval mode, with what it was trained on."""

    path: Path
    payload: dict[str, Any]
    sim: SimConfig
    agent: AgentConfig
    network: QNetwork
    step: int


def load_trained_network(path: str | Path) -> TrainedNetwork:
    """The online network of a checkpoint (or a run folder's last one); weights that do not fit the network
    its config describes are one `CheckpointError` line."""
    path, payload = read_checkpoint(path)
    sim, agent = trained_configs(payload)
    network = build_network(agent, sim)
    try:
        step = int(payload["step"])
        check_tensors(payload["agent"]["online"], network.state_dict(), f"{path}: its network")
        network.load_state_dict(payload["agent"]["online"])
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not the weights of the network it describes "
                              f"({type(exc).__name__}: {str(exc)[:120]})") from None
    network.eval()
    return TrainedNetwork(path, payload, sim, agent, network, step)


EXPLORE_STREAM = 7
"""The evaluation's ε draws come from the generator seeded with (episode seed, EXPLORE_STREAM)."""


class NetworkPolicy:
    """A Q-network as a policy: greedy on the mean of its quantiles, or with probability ε a uniform action, drawn
    from a stream seeded by each episode's seed. A training run evaluates its online network through it."""

    distributional = True  # its Z(s, ·, τ̂), one quantile for the expected-value algorithms
    sha256: str | None = None

    def __init__(self, network: QNetwork, *, name: str, algo: str, step: int, precision: str = "float32",
                 epsilon: float = 0.0):
        self.name, self.algo, self.step = name, algo, step
        self._network = network
        self._precision = precision  # act as the agent acted in training
        self._tau = quantile_midpoints(network.quantiles)
        self.epsilon = float(epsilon)
        self._explore = np.random.default_rng([0, EXPLORE_STREAM])

    def reset(self, seed: int) -> None:
        self._explore = np.random.default_rng([seed, EXPLORE_STREAM])

    @torch.no_grad()
    def quantiles(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Z(s, ·, τ) → (actions, quantiles)."""
        inputs = {key: torch.from_numpy(observation[key][None]) for key in self._network.keys}
        with autocast(self._precision, torch.device("cpu")):
            z = self._network(inputs, self._tau)
        return z[0].float().numpy()

    def decide(self, observation: dict[str, np.ndarray]) -> tuple[int, np.ndarray]:
        """The action (greedy, or with probability ε a uniform one) and the network's quantiles, for logs that
        show both."""
        z = self.quantiles(observation)
        if self.epsilon and self._explore.random() < self.epsilon:
            return int(self._explore.integers(z.shape[0])), z
        return int(z.mean(-1).argmax()), z

    def act(self, observation: dict[str, np.ndarray]) -> int:
        return self.decide(observation)[0]

    def describe(self) -> dict[str, object]:
        return {"kind": "network", "name": self.name, "algo": self.algo, "step": self.step, "epsilon": self.epsilon}


class CheckpointPolicy(NetworkPolicy):
    def __init__(self, path: str | Path, config: SimConfig, epsilon: float = 0.0):
        trained = load_trained_network(path)
        check_compatible(trained.path, trained.sim.to_dict(), config, trained.agent.sensors)
        check_precision(trained.agent.precision, "cpu")
        super().__init__(trained.network, name=str(trained.path), algo=trained.agent.algo, step=trained.step,
                         precision=trained.agent.precision, epsilon=epsilon)
        self.sha256 = _sha256(trained.path)

    def describe(self) -> dict[str, object]:
        """Provenance for reports: which checkpoint, exactly."""
        return {"kind": "checkpoint", "checkpoint": self.name, "sha256": self.sha256, "algo": self.algo,
                "step": self.step, "epsilon": self.epsilon}

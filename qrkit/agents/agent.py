"""One agent for every variant, dqn … qr-d3qn: acting, one gradient update, target sync, state."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import torch

from qrkit.agents.checkpoint import CheckpointError, check_tensors
from qrkit.agents.config import AGENT_LIMITS, AgentConfig
from qrkit.agents.diagnostics import ReturnBound, network_health
from qrkit.agents.losses import (
    chosen,
    distributional_target,
    huber_td_loss,
    logged_action_cross_entropy,
    quantile_huber_loss,
    quantile_midpoints,
    select_next_actions,
)
from qrkit.agents.networks import EXTRACTORS, QNetwork, q_values
from qrkit.agents.replay import Batch, ObservationSpec, ReplayBuffer, storage_bytes
from qrkit.agents.target_cache import TargetCache
from qrkit.config import SimConfig
from qrkit.errors import ConfigError
from qrkit.kernels import check_precision
from qrkit.malloc import available_memory
from qrkit.sim.sensors import SENSORS, Sensor


def build_network(agent: AgentConfig, sim: SimConfig) -> QNetwork:
    """The Q-network the agent config describes: an extractor per sensor, sized for the task, and the head."""
    extractors = {name: EXTRACTORS[name].from_config(agent, sim) for name in agent.sensors}
    return QNetwork(extractors, actions=len(sim.robot.actions), quantiles=agent.effective_quantiles,
                    dueling=agent.switches["dueling"], hidden=agent.hidden)


def autocast(precision: str, device: torch.device) -> torch.autocast:
    """The context the network runs in: bfloat16 autocast, or a no-op for float32."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bfloat16")


def replay_array(sensor: Sensor, sim: SimConfig) -> ObservationSpec:
    """What the replay stores of a sensor: one step's array in a slot (a stacked sensor's stacks are rebuilt by
    index), under its log column's name in checkpoints."""
    return ObservationSpec(sensor.step_shape(sim), sensor.dtype, stacked=sensor.stacked, state_name=sensor.column)


def build_replay(agent: AgentConfig, sim: SimConfig, seed: int, *, capacity: int | None = None) -> ReplayBuffer:
    """The replay the agent learns from: an array for each of its sensors, Table III's size and PER; or `capacity`
    observations instead of agent.replay_size: an offline run's, sized to hold its datasets
    (`LoggedData.observations`), or the size a checkpoint's replay has.

    Its memory is allocated lazily as it fills, so a replay larger than the machine's memory would only fail
    hours in (or take the machine down with it): one that needs more than is available now is refused here,
    with the figure.
    """
    sized = (f"agent.replay_size: {agent.replay_size} transitions" if capacity is None
             else f"a replay of {capacity} observations (the datasets' episodes and transitions)")
    fix = "lower agent.replay_size" if capacity is None else "train from fewer or smaller datasets"
    capacity = agent.replay_size if capacity is None else capacity
    most = AGENT_LIMITS["replay_size"][0]
    if capacity > most:
        raise ConfigError(f"{sized}: a replay holds at most {most} ({AGENT_LIMITS['replay_size'][1]}); {fix}")
    observations = {SENSORS[name].key: replay_array(SENSORS[name], sim) for name in agent.sensors}
    needed, available = storage_bytes(capacity, observations, sim.camera.frame_stack), available_memory()
    if available is not None and needed > available:
        raise ConfigError(f"{sized} take {needed / 2**30:.1f} GiB once the replay fills, and this machine has "
                          f"{available / 2**30:.1f} GiB available; {fix}")
    return ReplayBuffer(
        capacity,
        observations,
        frame_stack=sim.camera.frame_stack,
        prioritized=agent.per,
        alpha=agent.per_alpha,
        priority_eps=agent.per_eps,
        seed=seed,
    )


class Update(NamedTuple):
    """What one gradient step reports."""

    loss: float
    """The batch's mean loss, importance-weighted under PER."""
    priorities: np.ndarray
    """Each sample's loss, its new priority."""
    q_mean: float
    """The online network's mean Q(s, a) over the batch, for the actions taken. Watched over a run it
    shows divergence: estimates that climb past any return the rewards allow."""
    q_above: int
    """Rows whose Q(s, a) exceeds the largest return the reward allows from s (`diagnostics.ReturnBound`);
    0 where the reward has no such bound."""


class HeldOut(NamedTuple):
    """The online network on held-out logged transitions (`Agent.held_out`)."""

    td_error: float
    """The mean TD loss (the algorithm's, whatever the objective) against the target network."""
    action_agreement: float
    """The share of transitions whose logged action is the greedy one."""
    initial_value: float | None
    """The mean max_a Q(s_0, a) over the episodes' first states among them (None where there is none): what the
    agent expects to return from a start, against the returns the logs show."""


class Agent:
    """Online and target networks with their optimizer; the training loop owns replay and env."""

    def __init__(self, config: AgentConfig, sim: SimConfig, device: str | torch.device = "cpu", seed: int = 0):
        self.config = config
        self.device = torch.device(device)
        check_precision(config.precision, self.device.type)
        torch.manual_seed(seed)
        self.online = build_network(config, sim).to(self.device)
        self.target = copy.deepcopy(self.online).requires_grad_(False)
        # Fused Adam: one kernel for all parameters instead of a Python loop over them.
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=config.learning_rate, eps=config.adam_eps,
                                          fused=True)
        # QR-DQN's fractions, fixed: each output regresses its midpoint τ̂_i, in the head and in the loss.
        self.tau = quantile_midpoints(config.effective_quantiles, device=self.device)  # (N,)
        # Every row a target period can draw, up to one per replay slot's worth.
        self.target_cache = TargetCache(limit=min(config.batch_size * config.target_update, config.replay_size))
        self.bound = ReturnBound.of(sim)

    # -- acting --------------------------------------------------------------------------------

    @torch.no_grad()
    def quantiles(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Z(s, ·, τ) for one observation → (actions, quantiles)."""
        inputs = self._tensors({key: observation[key][None] for key in self.online.keys})
        with autocast(self.config.precision, self.device):
            z = self.online(inputs, self.tau)
        return z[0].float().cpu().numpy()

    def act(self, observation: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> int:
        """ε-greedy on the mean of the quantiles."""
        if rng.random() < epsilon:
            return int(rng.integers(self.online.actions))
        return int(self.quantiles(observation).mean(-1).argmax())

    # -- learning ------------------------------------------------------------------------------

    def update(self, batch: Batch, gamma: float) -> Update:
        """One gradient step on `batch`."""
        observation = self._tensors(batch.observation)
        z = self._z(observation)  # (B, A, N)
        action = torch.from_numpy(batch.action).to(self.device)
        current = chosen(z, action)  # (B, N)
        per_sample = self._objective(batch, z, action, current, gamma)  # (B,)
        loss = (torch.from_numpy(batch.weights).to(self.device) * per_sample).mean()  # eq. 9's importance weights
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.online.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        q = current.detach().mean(1)  # (B,): Q(s, a), the mean of the quantiles
        above = 0 if self.bound is None else int((q > self.bound.at(observation["goal"][:, 0])).sum())
        return Update(float(loss.detach()), per_sample.detach().cpu().numpy(), float(current.detach().mean()), above)

    @torch.no_grad()
    def held_out(self, batch: Batch, gamma: float, chunk: int = 256) -> HeldOut:
        """How the online network fits transitions it does not train on (a held-out split of the logs): the
        signals of learning that need no sim. Read `chunk` rows at a time (a camera batch is large)."""
        td, agree, starts = [], [], []
        for begin in range(0, len(batch), chunk):
            part = batch.rows(slice(begin, begin + chunk))
            z = self._z(self._tensors(part.observation))  # (b, A, N)
            action = torch.from_numpy(part.action).to(self.device)
            td.append(self._td_loss(chosen(z, action), part, gamma, cached=False))  # (b,)
            q = q_values(z)  # (b, A)
            agree.append(q.argmax(1) == action)
            starts.append(q[torch.from_numpy(part.first).to(self.device)].max(1).values)
        initial = torch.cat(starts)
        return HeldOut(float(torch.cat(td).mean()), float(torch.cat(agree).float().mean()),
                       float(initial.mean()) if len(initial) else None)

    def _z(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        """Z(s, ·) of the online network, (B, A, N) in float32 (the loss always is)."""
        with autocast(self.config.precision, self.device):
            return self.online(observation, self.tau).float()

    def _objective(self, batch: Batch, z: torch.Tensor, action: torch.Tensor, current: torch.Tensor,
                   gamma: float) -> torch.Tensor:
        """The per-transition loss `agent.objective` names (B,), for Z(s, ·) `z`, the logged `action` (B,) and
        `current` = Z(s, a)."""
        if self.config.objective == "bc":
            return logged_action_cross_entropy(q_values(z), action)
        per_sample = self._td_loss(current, batch, gamma, cached=True)
        if self.config.objective == "cql":  # CQL(H): the TD loss + α (logsumexp_a Q − Q(s, a_data))
            per_sample = per_sample + self.config.cql_alpha * logged_action_cross_entropy(q_values(z), action)
        return per_sample

    def _td_loss(self, current: torch.Tensor, batch: Batch, gamma: float, *, cached: bool) -> torch.Tensor:
        """The algorithm's TD loss per transition (B,), for `current` (B, N) = Z(s, a) of the logged actions;
        `cached` reads Z_target(s′) through the target cache (only for the replay's own transitions)."""
        switches = self.config.switches
        next_observation = self._tensors(batch.next_observation)
        reward = torch.from_numpy(batch.reward).to(self.device)
        terminated = torch.from_numpy(batch.terminated).to(self.device)
        with torch.no_grad(), autocast(self.config.precision, self.device):
            target_next = (self._target_next(batch.next_serial, next_observation) if cached
                           else self.target(next_observation, self.tau).float())  # (B, A, N)
            online_next = self.online(next_observation, self.tau).float() if switches["double"] else target_next
        next_action = select_next_actions(online_next, target_next, double=switches["double"])  # eq. 5
        target = distributional_target(reward, terminated, gamma, target_next, next_action)  # (B, N)
        if switches["distributional"]:
            return quantile_huber_loss(current, target, self.tau, self.config.kappa)  # eq. 7-8, (B,)
        return huber_td_loss(current[:, 0], target[:, 0], self.config.kappa)

    def health(self, batch: Batch) -> dict[str, object]:
        """The online network's feature norms and dead hidden units on `batch`'s states
        (`diagnostics.network_health`)."""
        return network_health(self.online, self._tensors(batch.observation))

    def _target_next(self, serials: np.ndarray, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        """Z_target(s′, ·) in float32, a pass only for the s′ not cached since the last sync."""
        def compute(positions: torch.Tensor) -> torch.Tensor:
            if len(positions) < len(serials):
                positions = positions.to(self.device)
                rows = {key: x[positions] for key, x in observation.items()}
            else:
                rows = observation
            return self.target(rows, self.tau).float()

        return self.target_cache.rows(serials, compute)

    def sync_target(self) -> None:
        self.target.load_state_dict(self.online.state_dict())
        self.target_cache.clear()

    # -- state ---------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {"online": self.online.state_dict(), "target": self.target.state_dict(),
                "optimizer": self.optimizer.state_dict(), "target_cache": self.target_cache.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Restore a `state_dict()`; tensors that do not fit these networks (or are not finite) are a
        CheckpointError naming the first, before anything is loaded."""
        for name in ("online", "target"):
            check_tensors(state[name], getattr(self, name).state_dict(), f"the {name} network")
        _check_optimizer(state["optimizer"], list(self.online.parameters()), self.optimizer.state_dict())
        if "target_cache" in state:
            _check_cache(state["target_cache"], (self.online.actions, self.config.effective_quantiles),
                         self.target_cache.limit)
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.target_cache.clear()
        if "target_cache" in state:  # checkpoints from before the cache resume with an empty one
            self.target_cache.load_state_dict(state["target_cache"], self.device)

    def _tensors(self, arrays: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """The arrays the network reads (its `keys`; others are ignored), as tensors on the device."""
        return {key: torch.from_numpy(np.ascontiguousarray(arrays[key])).to(self.device) for key in self.online.keys}



def _check_optimizer(state: Any, parameters: list[torch.Tensor], fresh: dict[str, Any]) -> None:
    """Adam's settings as this run's (the learning rate and the rest never change during a run), and its moments,
    one set per parameter, each with its parameter's shape and finite (torch casts a wrong shape in without a
    word and fails at the next update)."""
    groups = state.get("param_groups") if isinstance(state, dict) else None
    settings = ("params", "lr", "betas", "eps", "weight_decay", "amsgrad", "maximize")  # not torch's own flags

    def chosen(group: Any) -> Any:
        return {key: group.get(key) for key in settings} if isinstance(group, dict) else None

    if not isinstance(groups, list) or [chosen(g) for g in groups] != [chosen(g) for g in fresh["param_groups"]]:
        raise CheckpointError("the optimizer state: its settings (learning rate, eps, parameter groups) are not "
                              "this run's")
    moments = state.get("state") if isinstance(state, dict) else None
    if not isinstance(moments, dict) or not all(isinstance(k, int) and 0 <= k < len(parameters) for k in moments):
        raise CheckpointError("the optimizer state: not Adam's moments for this network")
    for index, entry in moments.items():
        expected = parameters[index]
        for key in ("exp_avg", "exp_avg_sq"):
            tensor = entry.get(key) if isinstance(entry, dict) else None
            if not isinstance(tensor, torch.Tensor) or tensor.shape != expected.shape:
                raise CheckpointError(f"the optimizer state: {key} of parameter {index} is not shaped as it")
            if not bool(torch.isfinite(tensor).all()):
                raise CheckpointError(f"the optimizer state: {key} of parameter {index} holds NaN or infinite values")


def _check_cache(state: Any, row: tuple[int, int], limit: int) -> None:
    """The target cache's rows: at most `limit`, one (actions, quantiles) row of finite values per distinct serial."""
    serials, rows = (state.get("serials"), state.get("rows")) if isinstance(state, dict) else (None, None)
    if not isinstance(serials, torch.Tensor) or not isinstance(rows, torch.Tensor) or serials.ndim != 1:
        raise CheckpointError("the target cache: not serials and rows")
    if len(serials) > limit or (len(serials) and (rows.shape != (len(serials), *row) or not rows.is_floating_point()
                                                  or not bool(torch.isfinite(rows).all()))):
        raise CheckpointError(f"the target cache: not up to {limit} finite rows of {row[0]} actions × {row[1]} "
                              "quantiles")
    if len(set(serials.tolist())) != len(serials):
        raise CheckpointError("the target cache: a serial is given twice")

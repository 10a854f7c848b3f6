"""One agent for every variant, dqn … qr-d3qn: acting, one gradient update, target sync, state."""

from __future__ import annotations

import copy

import numpy as np
import torch

from qrkit.agents.config import AgentConfig
from qrkit.agents.losses import chosen, distributional_target, huber_td_loss, quantile_huber_loss, select_next_actions
from qrkit.agents.networks import QNetwork
from qrkit.agents.replay import Batch, ReplayBuffer
from qrkit.agents.target_cache import TargetCache
from qrkit.config import SimConfig


def build_network(agent: AgentConfig, sim: SimConfig) -> QNetwork:
    """The Q-network the agent config describes, sized for the task's actions and sensors."""
    return QNetwork(
        actions=len(sim.robot.actions),
        quantiles=agent.effective_quantiles,
        dueling=agent.switches["dueling"],
        use_camera=agent.uses_camera,
        use_lidar=agent.uses_lidar,
        frame_stack=sim.camera.frame_stack,
        image_size=sim.camera.width,
        scan_beams=sim.lidar.beams,
        scan_chunk=agent.scan_chunk,
        scan_range_max=sim.lidar.range_max,
        goal_distance_scale=sim.world.size,
        conv_channels=agent.conv_channels,
        lstm_hidden=agent.lstm_hidden,
        hidden=agent.hidden,
    )


def autocast(precision: str, device: torch.device):
    """The context the network runs in: bfloat16 autocast, or a no-op for float32."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bfloat16")


def build_replay(agent: AgentConfig, sim: SimConfig, seed: int) -> ReplayBuffer:
    return ReplayBuffer(
        agent.replay_size,
        frame_shape=(sim.camera.height, sim.camera.width),
        frame_stack=sim.camera.frame_stack,
        scan_beams=sim.lidar.beams,
        use_frames=agent.uses_camera,
        prioritized=agent.per,
        alpha=agent.per_alpha,
        priority_eps=agent.per_eps,
        seed=seed,
    )


class Agent:
    """Online and target networks with their optimizer; the training loop owns replay and env."""

    def __init__(self, config: AgentConfig, sim: SimConfig, device: str | torch.device = "cpu", seed: int = 0):
        self.config = config
        self.device = torch.device(device)
        torch.manual_seed(seed)
        self.online = build_network(config, sim).to(self.device)
        self.target = copy.deepcopy(self.online).requires_grad_(False)
        # Fused Adam: one kernel for all parameters instead of a Python loop over them.
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=config.learning_rate, fused=True)
        # Every row a target period can draw, up to one per replay slot's worth.
        self.target_cache = TargetCache(limit=min(config.batch_size * config.target_update, config.replay_size))

    # -- acting --------------------------------------------------------------------------------

    @torch.no_grad()
    def quantiles(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Z(s, ·, τ) for one observation → (actions, quantiles)."""
        image = observation["image"][None] if self.config.uses_camera else None
        image, scan, goal = self._tensors(image, observation["scan"][None], observation["goal"][None])
        with autocast(self.config.precision, self.device):
            z = self.online(image, scan, goal)
        return z[0].float().cpu().numpy()

    def act(self, observation: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> int:
        """ε-greedy on the mean of the quantiles."""
        if rng.random() < epsilon:
            return int(rng.integers(self.online.actions))
        return int(self.quantiles(observation).mean(-1).argmax())

    # -- learning ------------------------------------------------------------------------------

    def update(self, batch: Batch, gamma: float) -> tuple[float, np.ndarray]:
        """One gradient step on `batch`; returns the mean loss and each sample's loss (its new priority)."""
        image, scan, goal = self._tensors(batch.image, batch.scan, batch.goal)
        next_image, next_scan, next_goal = self._tensors(batch.next_image, batch.next_scan, batch.next_goal)
        action = torch.from_numpy(batch.action).to(self.device)
        reward = torch.from_numpy(batch.reward).to(self.device)
        terminated = torch.from_numpy(batch.terminated).to(self.device)
        weights = torch.from_numpy(batch.weights).to(self.device)
        switches = self.config.switches
        with torch.no_grad(), autocast(self.config.precision, self.device):
            target_next = self._target_next(batch.next_serial, next_image, next_scan, next_goal)  # (B, A, N)
            online_next = self.online(next_image, next_scan, next_goal).float() if switches["double"] else target_next
        next_action = select_next_actions(online_next, target_next, double=switches["double"])  # eq. 5
        target = distributional_target(reward, terminated, gamma, target_next, next_action)  # (B, N)
        with autocast(self.config.precision, self.device):
            z = self.online(image, scan, goal)
        current = chosen(z.float(), action)  # (B, N); the loss is always float32
        if switches["distributional"]:
            per_sample = quantile_huber_loss(current, target, self.config.kappa)  # eq. 7-8, (B,)
        else:
            per_sample = huber_td_loss(current[:, 0], target[:, 0], self.config.kappa)
        loss = (weights * per_sample).mean()  # eq. 9's importance weights
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.online.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        return float(loss.detach()), per_sample.detach().cpu().numpy()

    def _target_next(self, serials: np.ndarray, image, scan, goal) -> torch.Tensor:
        """Z_target(s′, ·) in float32, a pass only for the s′ not cached since the last sync."""
        def compute(positions: torch.Tensor) -> torch.Tensor:
            if len(positions) < len(serials):
                positions = positions.to(self.device)
                image_, scan_, goal_ = (None if x is None else x[positions] for x in (image, scan, goal))
            else:
                image_, scan_, goal_ = image, scan, goal
            return self.target(image_, scan_, goal_).float()

        return self.target_cache.rows(serials, compute)

    def sync_target(self) -> None:
        self.target.load_state_dict(self.online.state_dict())
        self.target_cache.clear()

    # -- state ---------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {"online": self.online.state_dict(), "target": self.target.state_dict(),
                "optimizer": self.optimizer.state_dict(), "target_cache": self.target_cache.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.target_cache.clear()
        if "target_cache" in state:  # checkpoints from before the cache resume with an empty one
            self.target_cache.load_state_dict(state["target_cache"], self.device)

    def _tensors(self, image, scan, goal):
        image = torch.from_numpy(np.ascontiguousarray(image)).to(self.device) if self.config.uses_camera else None
        return image, torch.from_numpy(scan).to(self.device), torch.from_numpy(goal).to(self.device)


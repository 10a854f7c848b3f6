"""What shows a Q-network going wrong while it trains, or after: its Q estimates against the largest return
the task's reward allows, each extractor's feature norm, the head's dead hidden units, and how strongly
each input steers the greedy action (docs/paper-mapping.md, "The camera + lidar network").

These are the instruments behind the camera + lidar net's failure: its Q climbing past any reachable
return, the flattened conv output (2304 unbounded ReLU features) outgrowing the 67 others, most hidden
units dead, and the greedy action following the image while ignoring the goal.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from qrkit.agents.networks import QNetwork, q_values
from qrkit.config import SimConfig


@dataclass(frozen=True)
class ReturnBound:
    """The largest discounted return the reward allows from a state at goal distance d:
    goal_reward + progress_scale · d.

    Table II's progress term telescopes: Σ_t γ^(t-1) (d_(t-1) − d_t) = d_0 − Σ_t (γ^(t-1) − γ^t) d_t − lim γ^T d_T
    ≤ d_0, as every d_t ≥ 0; the goal reward comes at most once, and the obstacle, smoothness and collision
    terms are never positive. So no policy's return, hence no correct Q(s, a), exceeds it, and from any state
    it is at most goal_reward + progress_scale × the world's diagonal (`task_max`: 21.4 on the small world,
    24.2 on the paper's).
    """

    goal_reward: float
    progress_scale: float
    diagonal: float

    @classmethod
    def of(cls, sim: SimConfig) -> ReturnBound | None:
        """The bound of `sim`'s reward; None where a term of it can be positive beyond the above (a positive
        penalty, a negative scale), and no such bound holds."""
        r = sim.reward
        if r.obstacle_penalty > 0 or r.collision_penalty > 0 or r.smoothness_scale < 0 or r.progress_scale < 0:
            return None
        return cls(max(r.goal_reward, 0.0), r.progress_scale, math.sqrt(2) * sim.world.size)

    @property
    def task_max(self) -> float:
        return self.goal_reward + self.progress_scale * self.diagonal

    def at(self, goal_distance: Tensor) -> Tensor:
        """(B,) goal distances (m) → (B,) bounds."""
        return self.goal_reward + self.progress_scale * goal_distance.clamp(max=self.diagonal)


def hidden_layers(network: QNetwork) -> list[torch.nn.Sequential]:
    """The head's streams (value and advantage, or the single one), each Linear → ReLU → Linear."""
    streams = [network.value_head, network.advantage_head] if network.dueling else [network.q_head]
    return [stream for stream in streams if stream is not None]


@torch.no_grad()
def network_health(network: QNetwork, observation: Mapping[str, Tensor]) -> dict[str, object]:
    """On a batch: each extractor's mean feature L2 norm per row, and the share of the head's hidden units
    that are dead (no row activates them)."""
    norms, parts = {}, []
    for name, key in zip(network.sensors, network.keys):
        features = getattr(network, name)(observation[key]).float()  # (B, F_sensor)
        norms[name] = float(features.norm(dim=1).mean())
        parts.append(features)
    features = torch.cat(parts, dim=1)  # (B, F)
    dead = total = 0
    for stream in hidden_layers(network):
        active = stream[0](features) > 0  # (B, hidden): the ReLU's input
        dead += int((~active.any(dim=0)).sum())
        total += active.shape[1]
    return {"feature_norm": norms, "dead_units": dead / total}


@torch.no_grad()
def swap_sensitivity(network: QNetwork, tau: Tensor, observation: Mapping[str, Tensor],
                     rng: np.random.Generator) -> dict[str, float]:
    """Per observation key: how often the greedy action changes when that key's value is swapped between the
    batch's states (each row gets another row's value, the other keys kept). 0: the key does not steer."""
    rows = next(iter(observation.values())).shape[0]
    if rows < 2:
        raise ValueError("swapping inputs needs at least two states")
    greedy = q_values(network(observation, tau).float()).argmax(1)  # (B,)
    order = rng.permutation(rows)
    others = torch.from_numpy(np.roll(order, 1)[np.argsort(order)])  # row i gets row others[i] ≠ i
    changed = {}
    for key in network.keys:
        swapped = {**observation, key: observation[key][others]}
        changed[key] = float((q_values(network(swapped, tau).float()).argmax(1) != greedy).float().mean())
    return changed

"""QR-D3QN network of Sec. III.B (Fig. 4): an extractor per sensor, spliced, and a quantile head → Z(s, ·, τ).

Each input has its extractor, named in `EXTRACTORS`: the camera's frame stack → three conv layers, the
lidar scan → an LSTM, the goal state → (distance, sin bearing, cos bearing). `AgentConfig.sensors` picks
them; their features are concatenated (the "splice" of Fig. 4) and the head on top gives quantile
values, dueling or a single stream (D3QN vs DQN), N quantiles or one (QR-* vs the expectation-only
baselines).

An extractor is a module with `key` (the observation key it reads), `features` (the width of its
output) and `from_config(agent, sim)`. Each is the very module that holds its parameters, so the
state dict's names (`camera.0.weight`, `lidar.weight_ih_l0`, …) and the parameters' creation order
(extractors in sensor order, then the head) are what they were when the sensors were branches of
one class, and older checkpoints load.

The output is `[B, actions, len(τ)]`; at the midpoints, `q_values(z)` turns it into expectations `[B, actions]`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

if TYPE_CHECKING:
    from collections.abc import Mapping

    from qrkit.agents.config import AgentConfig
    from qrkit.config import SimConfig

# The Nature-CNN layers (Mnih et al. 2015) that the paper's "three-layer convolution" follows:
# (kernel, stride) of each conv, channels from the `conv_channels` argument.
_CONV_GEOMETRY = ((8, 4), (4, 2), (3, 1))


def q_values(z: Tensor) -> Tensor:
    """Expected return per action: the mean over the (equally weighted) quantiles."""
    return z.mean(-1)  # (B, A, N) -> (B, A)


def conv_output_size(image_size: int) -> int:
    """Side length of the last conv feature map for a square `image_size` input (no padding)."""
    side = image_size
    for kernel, stride in _CONV_GEOMETRY:
        side = (side - kernel) // stride + 1
        if side < 1:
            raise ValueError(f"image_size={image_size} is too small for the Nature-CNN layers")
    return side


def _two_layers(inputs: int, hidden: int, outputs: int) -> nn.Sequential:
    # "two completely connected layers" per stream (Sec. III.B): hidden -> out.
    return nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, outputs))


# -- extractors, one per sensor -----------------------------------------------------------------


class CameraExtractor(nn.Sequential):
    """The frame stack through three conv layers, flattened (Sec. III.B).

    frame_stack: stacked grayscale frames, the conv input channels (Sec. III.A: 4).
    image_size: side of the square frames (Sec. III.A: 80).
    channels: output channels of the three conv layers.
    projection: 0 splices the flattened conv output as it is (2304 unbounded ReLU features at 80×80);
        P > 0 projects it to P features through Linear → LayerNorm → tanh (the DrQ-v2 / SAC-AE "trunk"),
        so the camera's features are bounded and as wide as the other sensors' instead of outweighing
        them 2304 to 67 (docs/paper-mapping.md, "The camera + lidar network").
    """

    key = "image"

    def __init__(self, *, frame_stack: int, image_size: int, channels: tuple[int, int, int], projection: int = 0):
        if len(channels) != len(_CONV_GEOMETRY):
            raise ValueError(f"conv_channels needs {len(_CONV_GEOMETRY)} entries, got {channels}")
        layers: list[nn.Module] = []
        inputs = frame_stack
        for outputs, (kernel, stride) in zip(channels, _CONV_GEOMETRY):
            layers += [nn.Conv2d(inputs, outputs, kernel, stride), nn.ReLU()]
            inputs = outputs
        layers.append(nn.Flatten())
        flat = inputs * conv_output_size(image_size) ** 2
        if projection:
            # After the conv layers, so their parameter names are those of a network without it.
            layers += [nn.Linear(flat, projection), nn.LayerNorm(projection), nn.Tanh()]
        super().__init__(*layers)
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # torch's stubs lack this form
        self.features = projection or flat

    @classmethod
    def from_config(cls, agent: AgentConfig, sim: SimConfig) -> CameraExtractor:
        return cls(frame_stack=sim.camera.frame_stack, image_size=sim.camera.width, channels=agent.conv_channels,
                   projection=agent.camera_projection)

    def forward(self, image: Tensor) -> Tensor:
        """image uint8 (B, C, H, W) → (B, C3 * h * w)."""
        if image.dtype != torch.uint8:
            # The scaling below assumes raw pixels; a pre-normalised float image would silently
            # be divided again, so refuse anything else.
            raise TypeError(f"image must be uint8 (raw pixels), got {image.dtype}")
        pixels = image.to(torch.float32).div_(255.0)  # (B, C, H, W) in [0, 1]
        # The conv weights are channels_last: oneDNN's convolutions run about twice as fast so on a
        # CPU (bench/). With gradients the input goes channels_last too (the backward pass is faster);
        # without, oneDNN takes the NCHW input as it is faster than a transposing copy would be: the same
        # numbers with its AVX-512 kernels, the same within float32 rounding with its AVX2 ones.
        if torch.is_grad_enabled():
            pixels = pixels.contiguous(memory_format=torch.channels_last)
        return super().forward(pixels)  # (B, C3 * h * w)


class LidarExtractor(nn.LSTM):
    """The scan through an LSTM, its last hidden state the features (Sec. III.A).

    The scan is fed as beams/chunk steps of `chunk` neighbouring beams: 18 steps of 10 instead of
    180 scalar steps keeps the sequential part short (the recurrence is what costs on CPU).

    beams: lidar beams per scan (180 over [-90°, 90°]).
    chunk: beams per LSTM step; it must divide `beams`.
    range_max: lidar range limit (m), scales ranges into (0, 1].
    hidden: LSTM hidden size, the feature size.
    """

    key = "scan"

    def __init__(self, *, beams: int, chunk: int, range_max: float, hidden: int):
        if chunk < 1 or beams % chunk:
            raise ValueError(f"scan_chunk={chunk} must divide scan_beams={beams}")
        if range_max <= 0:
            raise ValueError(f"range_max must be positive, got {range_max}")
        super().__init__(input_size=chunk, hidden_size=hidden, batch_first=True)
        self.beams, self.chunk, self.range_max = beams, chunk, float(range_max)
        self.features = hidden

    @classmethod
    def from_config(cls, agent: AgentConfig, sim: SimConfig) -> LidarExtractor:
        return cls(beams=sim.lidar.beams, chunk=agent.scan_chunk, range_max=sim.lidar.range_max,
                   hidden=agent.lstm_hidden)

    def forward(self, scan: Tensor) -> Tensor:  # type: ignore[override]  # an extractor, not a drop-in LSTM
        """scan (B, beams) in metres → (B, hidden)."""
        steps = scan.reshape(scan.shape[0], self.beams // self.chunk, self.chunk)  # (B, T, chunk)
        _, (h_n, _) = super().forward(steps / self.range_max)  # h_n: (1, B, H)
        return h_n[-1]  # (B, H): last hidden state


class GoalExtractor(nn.Module):
    """The goal state (distance, bearing) as (distance / scale, sin bearing, cos bearing); no weights.

    The bearing wraps at ±π: fed raw, two nearly equal directions just either side of "behind"
    would look maximally different; (sin, cos) is continuous across the wrap.

    distance_scale: goal distance (m) divided by this (the world's size).
    """

    key = "goal"
    features = 3

    def __init__(self, *, distance_scale: float):
        super().__init__()
        if distance_scale <= 0:
            raise ValueError(f"distance_scale must be positive, got {distance_scale}")
        self.distance_scale = float(distance_scale)

    @classmethod
    def from_config(cls, agent: AgentConfig, sim: SimConfig) -> GoalExtractor:
        return cls(distance_scale=sim.world.size)

    def forward(self, goal: Tensor) -> Tensor:
        """goal (B, 2) → (B, 3)."""
        distance, bearing = goal[:, 0], goal[:, 1]  # (B,), (B,)
        return torch.stack((distance / self.distance_scale, torch.sin(bearing), torch.cos(bearing)), dim=1)


Extractor = CameraExtractor | LidarExtractor | GoalExtractor
"""A module with `key` (the observation it reads), `features` (its output width) and `from_config`."""

EXTRACTORS: dict[str, type[Extractor]] = {
    "camera": CameraExtractor,
    "lidar": LidarExtractor,
    "goal": GoalExtractor,
}
"""Sensor name (as `AgentConfig.sensors` gives it) → its extractor."""


# -- the network ----------------------------------------------------------------------------------


class QNetwork(nn.Module):
    """Quantile Q-network Z(s, a, τ): the extractors' features spliced, then the quantile head.

    extractors: sensor name → extractor, in the order their features are concatenated; each becomes
        the submodule of its name.
    actions: number of discrete actions A (Table I: 11).
    quantiles: number of quantiles N (Table III: 30); 1 gives an expectation-only network.
    dueling: value + advantage streams (eq. 6, per quantile); False gives one stream.
    hidden: width of the hidden fully connected layer of each stream.
    """

    def __init__(self, extractors: Mapping[str, Extractor], *, actions: int, quantiles: int, dueling: bool,
                 hidden: int):
        super().__init__()
        if actions < 1 or quantiles < 1:
            raise ValueError("actions and quantiles must be at least 1")
        if not extractors:
            raise ValueError("the network needs a sensor")
        self.actions = actions
        self.quantiles = quantiles
        self.dueling = dueling
        self.sensors = tuple(extractors)
        for name, extractor in extractors.items():
            self.add_module(name, extractor)
        self.keys = tuple(extractor.key for extractor in extractors.values())  # what `forward` reads
        self.feature_dim = sum(extractor.features for extractor in extractors.values())

        outputs = actions * quantiles
        if dueling:
            # DEVIATION from the paper (Sec. III.B gives the value stream the shape [batch, 1]).
            # With a scalar V, mean_a Z(s, a, τ_i) = V(s) for every τ_i (the advantages are
            # centred per quantile), so the action-averaged distribution is a single point and no
            # spread can be represented by V. The value stream here outputs one value per quantile,
            # [B, 1, N], and eq. 6 is applied per quantile: Z = V + A - mean_a A.
            self.value_head: nn.Sequential | None = _two_layers(self.feature_dim, hidden, quantiles)
            self.advantage_head: nn.Sequential | None = _two_layers(self.feature_dim, hidden, outputs)
            self.q_head: nn.Sequential | None = None
        else:
            self.value_head = None
            self.advantage_head = None
            self.q_head = _two_layers(self.feature_dim, hidden, outputs)

    def forward(self, observation: Mapping[str, Tensor], tau: Tensor) -> Tensor:
        """Z(s, ·, τ): `observation` holds a batch (B, ...) under each of `keys` (the camera's image uint8
        (B, C, H, W), the scan (B, beams), the goal (B, 2)); τ (N',) the fractions → (B, actions, N')."""
        return self.head(self.features(observation), tau)

    def features(self, observation: Mapping[str, Tensor]) -> Tensor:
        """Every extractor's features, concatenated in sensor order → (B, F)."""
        parts = []
        for name, key in zip(self.sensors, self.keys):
            if key not in observation:
                raise ValueError(f"this network reads {key!r} (its {name}); the observation has {sorted(observation)}")
            parts.append(getattr(self, name)(observation[key]))
        return torch.cat(parts, dim=1)  # (B, F): the "splice" of Fig. 4

    def head(self, features: Tensor, tau: Tensor) -> Tensor:
        """Z(s, ·, τ) from the features (B, F) at the fractions τ (N',) in [0, 1] → (B, A, N').

        The head has N outputs per action, θ_i(s, a), one per midpoint τ̂_i = (2i + 1) / (2N): the
        distribution is N equally weighted Diracs, whose quantile function is a step holding θ_i on
        [i/N, (i + 1)/N). τ is read off that step, so the midpoints give the N outputs in order.
        """
        batch = features.shape[0]
        if self.q_head is not None:
            z = self.q_head(features).view(batch, self.actions, self.quantiles)  # (B, A, N)
        else:
            assert self.value_head is not None and self.advantage_head is not None  # dueling
            value = self.value_head(features).view(batch, 1, self.quantiles)  # (B, 1, N)
            advantage = self.advantage_head(features).view(batch, self.actions, self.quantiles)  # (B, A, N)
            z = value + advantage - advantage.mean(dim=1, keepdim=True)  # (B, A, N), eq. 6 per quantile
        step = (tau * self.quantiles).long().clamp_(0, self.quantiles - 1)  # (N',): the output holding each τ
        return z.index_select(2, step)  # (B, A, N')


def parameter_count(module: nn.Module) -> int:
    """Number of trainable scalars."""
    return sum(math.prod(p.shape) for p in module.parameters() if p.requires_grad)

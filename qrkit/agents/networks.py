"""QR-D3QN network of Sec. III.B (Fig. 4): camera CNN + lidar LSTM + goal state → Z(s, ·, τ).

One class covers every variant the agent switches between: dueling or a single stream (D3QN vs DQN),
N quantiles or one (QR-* vs the expectation-only baselines), camera + lidar or either sensor alone.

The output is always `[B, actions, quantiles]`; `q_values(z)` turns it into expectations `[B, actions]`.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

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


class QNetwork(nn.Module):
    """Quantile Q-network Z(s, a, τ̂_i) from camera frames, a lidar scan and the goal state.

    Keyword arguments:
        actions: number of discrete actions A (Table I: 11).
        quantiles: number of quantiles N (Table III: 30); 1 gives an expectation-only network.
        dueling: value + advantage streams (eq. 6, per quantile); False gives one stream.
        use_camera: build the conv branch; False ignores the image (it may be None).
        use_lidar: build the LSTM branch; False ignores the scan (it may be None). At least one of
            the two sensors must be used.
        frame_stack: stacked grayscale frames, the conv input channels (Sec. III.A: 4).
        image_size: side of the square frames (Sec. III.A: 80).
        scan_beams: lidar beams per scan (180 over [-90°, 90°]).
        scan_chunk: beams per LSTM step; the scan is fed as `scan_beams / scan_chunk` steps.
        scan_range_max: lidar range limit (m), scales ranges into (0, 1].
        goal_distance_scale: goal distance (m) divided by this before entering the net.
        conv_channels: output channels of the three conv layers.
        lstm_hidden: LSTM hidden size (the lidar feature size).
        hidden: width of the hidden fully connected layer of each stream.
    """

    def __init__(
        self,
        *,
        actions: int = 11,
        quantiles: int = 30,
        dueling: bool = True,
        use_camera: bool = True,
        use_lidar: bool = True,
        frame_stack: int = 4,
        image_size: int = 80,
        scan_beams: int = 180,
        scan_chunk: int = 10,
        scan_range_max: float = 10.0,
        goal_distance_scale: float = 30.0,
        conv_channels: tuple[int, int, int] = (32, 64, 64),
        lstm_hidden: int = 64,
        hidden: int = 256,
    ):
        super().__init__()
        if actions < 1 or quantiles < 1:
            raise ValueError("actions and quantiles must be at least 1")
        if not (use_camera or use_lidar):
            raise ValueError("the network needs a sensor: use_camera, use_lidar or both")
        if scan_chunk < 1 or scan_beams % scan_chunk:
            raise ValueError(f"scan_chunk={scan_chunk} must divide scan_beams={scan_beams}")
        if len(conv_channels) != len(_CONV_GEOMETRY):
            raise ValueError(f"conv_channels needs {len(_CONV_GEOMETRY)} entries, got {conv_channels}")
        if scan_range_max <= 0 or goal_distance_scale <= 0:
            raise ValueError("scan_range_max and goal_distance_scale must be positive")
        self.actions = actions
        self.quantiles = quantiles
        self.dueling = dueling
        self.use_camera = use_camera
        self.use_lidar = use_lidar
        self.scan_beams = scan_beams
        self.scan_chunk = scan_chunk
        self.scan_range_max = float(scan_range_max)
        self.goal_distance_scale = float(goal_distance_scale)

        # -- camera: three conv layers, then flatten (Sec. III.B) -------------------------------
        self.camera: nn.Sequential | None = None
        camera_features = 0
        if use_camera:
            layers: list[nn.Module] = []
            channels = frame_stack
            for out_channels, (kernel, stride) in zip(conv_channels, _CONV_GEOMETRY):
                layers += [nn.Conv2d(channels, out_channels, kernel, stride), nn.ReLU()]
                channels = out_channels
            layers.append(nn.Flatten())
            self.camera = nn.Sequential(*layers).to(memory_format=torch.channels_last)
            camera_features = channels * conv_output_size(image_size) ** 2

        # -- lidar: an LSTM over the scan (Sec. III.A) ------------------------------------------
        # Fed as beams/chunk steps of `chunk` neighbouring beams: 18 steps of 10 instead of 180
        # scalar steps keeps the sequential part short (the recurrence is what costs on CPU).
        self.lidar: nn.LSTM | None = None
        lidar_features = 0
        if use_lidar:
            self.lidar = nn.LSTM(input_size=scan_chunk, hidden_size=lstm_hidden, batch_first=True)
            lidar_features = lstm_hidden

        # -- goal state: (distance / scale, sin bearing, cos bearing) ----------------------------
        # The bearing wraps at ±π: fed raw, two nearly equal directions just either side of
        # "behind" would look maximally different; (sin, cos) is continuous across the wrap.
        goal_features = 3

        self.feature_dim = camera_features + lidar_features + goal_features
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

    # -- features ------------------------------------------------------------------------------

    def _camera_features(self, image: Tensor) -> Tensor:
        if image.dtype != torch.uint8:
            # The scaling below assumes raw pixels; a pre-normalised float image would silently
            # be divided again, so refuse anything else.
            raise TypeError(f"image must be uint8 (raw pixels), got {image.dtype}")
        pixels = image.to(torch.float32).div_(255.0)  # (B, C, H, W) in [0, 1]
        # The conv weights are channels_last: oneDNN's convolutions run about twice as fast so on a
        # CPU (bench/). With gradients the input goes channels_last too (the backward pass is faster);
        # without, oneDNN takes the NCHW input as it is faster than a transposing copy would be, and
        # gives the same numbers.
        if torch.is_grad_enabled():
            pixels = pixels.contiguous(memory_format=torch.channels_last)
        return self.camera(pixels)  # (B, C3 * h * w)

    def _scan_features(self, scan: Tensor) -> Tensor:
        batch = scan.shape[0]
        steps = scan.reshape(batch, self.scan_beams // self.scan_chunk, self.scan_chunk)  # (B, T, chunk)
        _, (h_n, _) = self.lidar(steps / self.scan_range_max)  # h_n: (1, B, H)
        return h_n[-1]  # (B, H): last hidden state

    def _goal_features(self, goal: Tensor) -> Tensor:
        distance, bearing = goal[:, 0], goal[:, 1]  # (B,), (B,)
        return torch.stack(
            (distance / self.goal_distance_scale, torch.sin(bearing), torch.cos(bearing)), dim=1
        )  # (B, 3)

    # -- forward -------------------------------------------------------------------------------

    def forward(self, image: Tensor | None, scan: Tensor | None, goal: Tensor) -> Tensor:
        """Z(s, ·, ·): image uint8 (B, C, H, W) or None without camera, scan (B, beams) or None without
        lidar, goal (B, 2).

        Returns quantile values (B, actions, quantiles) at the midpoints τ̂_i = (2i + 1) / (2N).
        """
        parts = []
        if self.camera is not None:
            if image is None:
                raise ValueError("this network uses the camera: image must not be None")
            parts.append(self._camera_features(image))
        if self.lidar is not None:
            if scan is None:
                raise ValueError("this network uses the lidar: scan must not be None")
            parts.append(self._scan_features(scan))
        parts.append(self._goal_features(goal))
        features = torch.cat(parts, dim=1)  # (B, F): the "splice" of Fig. 4
        batch = features.shape[0]
        if self.q_head is not None:
            return self.q_head(features).view(batch, self.actions, self.quantiles)  # (B, A, N)
        value = self.value_head(features).view(batch, 1, self.quantiles)  # (B, 1, N)
        advantage = self.advantage_head(features).view(batch, self.actions, self.quantiles)  # (B, A, N)
        return value + advantage - advantage.mean(dim=1, keepdim=True)  # (B, A, N), eq. 6 per quantile


def parameter_count(module: nn.Module) -> int:
    """Number of trainable scalars."""
    return sum(math.prod(p.shape) for p in module.parameters() if p.requires_grad)

"""Each sensor the robot carries, described once: its name, the observation key, the array a log and a replay
hold of it, one step's shape and dtype, whether the env stacks it, and its observation space.

What reads a sensor derives from here: the env's observation space (`qrkit.sim.env`), the replay's arrays
(`qrkit.agents.agent.build_replay`), the log columns a replay is prefilled from (`qrkit.train.prefill`) and the
torch view's fields (`qrkit.log.torch_view`); the agent's extractors (`qrkit.agents.networks.EXTRACTORS`) are
named by `name` and read `key` (tests/test_sensors.py checks them against this table).

Each array has one name. `name` names the sensor, not an array. `key` is the observation: for the camera, the
stack of its last `frame_stack` frames (image); `column` is the episode's sequence of one-step arrays (frames,
scans, goals) that a log holds and a replay stores once, from which the observations are stacked.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from qrkit.config import SimConfig


@dataclass(frozen=True)
class Sensor:
    name: str
    """As `AgentConfig.sensors` and `EXTRACTORS` name it: camera, lidar, goal."""
    key: str
    """The observation key, and the field of a transition (`Transitions`, the torch view): image, scan, goal."""
    column: str
    """The one-array-per-step column of an `EpisodeLog`, and the array's name in a replay checkpoint."""
    dtype: type
    step_shape: Callable[[SimConfig], tuple[int, ...]]
    """One step's array: the camera's single frame, a scan, the goal (distance, bearing)."""
    stacked: bool
    """The observation is the last `camera.frame_stack` steps' arrays, oldest first (the camera's)."""
    bounds: Callable[[SimConfig], tuple[np.ndarray | float, np.ndarray | float]]
    """The observation space's low and high."""

    def shape(self, sim: SimConfig) -> tuple[int, ...]:
        """The observation's shape: the stack of frames for a stacked sensor, else one step's."""
        return (sim.camera.frame_stack, *self.step_shape(sim)) if self.stacked else self.step_shape(sim)

    def space(self, sim: SimConfig) -> Any:
        """The observation's `gymnasium.spaces.Box` (gymnasium loads here: readers of logs need none of it)."""
        from gymnasium import spaces

        low, high = self.bounds(sim)
        return spaces.Box(low, high, self.shape(sim) if np.isscalar(low) else None, self.dtype)


def _goal_bounds(sim: SimConfig) -> tuple[np.ndarray, np.ndarray]:
    diagonal = math.sqrt(2) * sim.world.size  # no goal is farther than the world's diagonal
    return np.array([0.0, -math.pi], np.float32), np.array([diagonal, math.pi], np.float32)


SENSORS: dict[str, Sensor] = {sensor.name: sensor for sensor in (
    Sensor("camera", "image", "frames", np.uint8, lambda sim: (sim.camera.height, sim.camera.width), True,
           lambda sim: (0, 255)),
    Sensor("lidar", "scan", "scans", np.float32, lambda sim: (sim.lidar.beams,), False,
           lambda sim: (sim.lidar.range_min, sim.lidar.range_max)),
    Sensor("goal", "goal", "goals", np.float32, lambda sim: (2,), False, _goal_bounds),
)}
"""Every sensor, in the order the env's observation lists them."""


def stack_lookback(frame_stack: int, steps: np.ndarray) -> np.ndarray:
    """How many steps back each position of a frame stack looks, oldest first, for observations at episode
    steps `steps` (B,) → (B, S): S − 1, …, 1, 0, clipped at the episode's first step, so that after a reset the
    stack is the first frame repeated. The one rule the env, the log reader and the replay stack by."""
    return np.minimum(np.arange(frame_stack - 1, -1, -1)[None, :], np.asarray(steps)[:, None])

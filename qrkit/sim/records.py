"""The typed record of one env step: everything a log needs to store and a reader to rebuild."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OUTCOMES = ("success", "collision", "timeout")


@dataclass(frozen=True)
class StepRecord:
    step: int
    """0 for the state after reset, then 1, 2, … after each action."""
    sim_time_ns: int
    """Simulated time in integer nanoseconds: step × control period."""
    pose: np.ndarray
    """(x, y, yaw) float64, yaw wrapped to [-pi, pi]."""
    twist: tuple[float, float]
    """Commanded (v m/s, ω rad/s) of the action that led here; (0, 0) after reset."""
    action: int
    """Action id that led here; -1 after reset."""
    frame: np.ndarray
    """Newest camera frame, uint8 (H, W)."""
    scan: np.ndarray
    """Lidar ranges, float32 (beams,)."""
    goal: np.ndarray
    """Goal state (distance m, angle rad from heading, counter-clockwise positive), float32 (2,)."""
    reward: float
    """Sum of `reward_terms`; 0 after reset."""
    reward_terms: dict[str, float]
    terminated: bool
    truncated: bool
    outcome: str | None
    """One of OUTCOMES once the episode has ended, else None."""
    path_length: float
    """Metres driven since reset."""

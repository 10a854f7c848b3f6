"""The values an episode may hold: what a well-formed file can still get wrong, for both readers.

A file can decode cleanly and still carry an action id outside Table I, a NaN range or an infinite
reward: the replay then fails far from the file ("priorities must be finite"), or learns from
nonsense. `read_episode` refuses such a file; `qrkit info` reports it.
"""

from __future__ import annotations

import numpy as np

from qrkit.config import SimConfig


def value_problems(config: SimConfig, *, actions: np.ndarray | None = None, rewards: np.ndarray | None = None,
                   goals: np.ndarray | None = None, scans: np.ndarray | None = None) -> list[str]:
    """What is wrong with the per-step columns given (row 0 is the state after reset, with no action)."""
    problems = []
    if actions is not None and len(actions) > 1:
        taken = np.asarray(actions[1:])
        bad = np.flatnonzero((taken < 0) | (taken >= len(config.robot.actions)))
        if len(bad):
            problems.append(f"{len(bad)} action ids outside the config's {len(config.robot.actions)} actions "
                            f"(first: {int(taken[bad[0]])} at step {int(bad[0]) + 1})")
    for name, column in (("rewards", rewards), ("goal states", goals)):
        if column is not None and not np.isfinite(column).all():
            problems.append(f"{name} that are not finite (first at step {_first(~np.isfinite(column))})")
    if scans is not None and scans.size:
        low, high = config.lidar.range_min, config.lidar.range_max
        outside = ~np.isfinite(scans) | (scans < np.float32(low)) | (scans > np.float32(high))
        if outside.any():
            problems.append(f"lidar ranges that are not finite or outside [{low}, {high}] m "
                            f"(first at step {_first(outside)})")
    return problems


def _first(mask: np.ndarray) -> int:
    return int(np.argwhere(mask)[0][0])

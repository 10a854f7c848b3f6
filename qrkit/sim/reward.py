"""The reward of the paper's Table II, one named term each, plus the collision penalty.

Terms are kept apart (the env reports them in `info` and logs store them) and summed in the fixed
order of `TERMS`, so a total is reproducible to the bit.
"""

from __future__ import annotations

from qrkit.config import RewardConfig

TERMS = ("obstacle", "progress", "smoothness", "goal", "collision")


def reward_terms(
    config: RewardConfig,
    *,
    previous_obstacle_clearance: float,
    obstacle_clearance: float,
    previous_goal_distance: float,
    goal_distance: float,
    previous_twist: tuple[float, float],
    twist: tuple[float, float],
    success: bool,
    collision: bool,
) -> dict[str, float]:
    """Each term of Table II for one step; `sum(terms.values())` is the step reward."""
    (v0, w0), (v1, w1) = previous_twist, twist
    inside = obstacle_clearance < config.obstacle_distance
    if config.obstacle_mode == "on_entry":
        inside = inside and previous_obstacle_clearance >= config.obstacle_distance
    return {
        # "Enter within 1.5 m of obstacles: -1": on the step that enters the zone, or on every step
        # spent in it (reward.obstacle_mode; docs/paper-mapping.md says why on_entry is the paper's).
        "obstacle": config.obstacle_penalty if inside else 0.0,
        # "Close to the target: 0.1 (d_{t-1} - d_t)"; "away" is the same expression, negative.
        "progress": config.progress_scale * (previous_goal_distance - goal_distance),
        # "Linear or angular velocity changes: -0.01 (ω_t - ω_{t-1} + v_t - v_{t-1})", taken in
        # absolute value: a change in either direction costs.
        "smoothness": -config.smoothness_scale * (abs(w1 - w0) + abs(v1 - v0)),
        "goal": config.goal_reward if success else 0.0,
        "collision": config.collision_penalty if collision else 0.0,
    }


def total_reward(terms: dict[str, float]) -> float:
    total = 0.0
    for name in TERMS:
        total += terms[name]
    return total

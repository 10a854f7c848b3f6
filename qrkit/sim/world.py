"""The navigation world: a walled square of cube obstacles, a start pose and a goal cylinder.

A world is plain data drawn from a seeded numpy Generator, so one seed gives one world. The map is
centred on the origin: the floor spans [-size/2, size/2] in x and y and the walls stand outside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from qrkit.config import SIM_LIMITS, WorldConfig
from qrkit.errors import WorldGenerationError
from qrkit.sim.geometry import distance_to_boxes

# Rejection sampling gives up after this many draws per object: far beyond what a feasible world
# needs (the paper world places 40 cubes in ~45 draws), small enough to fail fast.
_DRAWS_PER_OBJECT = 200
# Cubes may cover at most this share of the floor; denser worlds rarely have a free path.
_MAX_FILL = 0.5


@dataclass(frozen=True)
class World:
    size: float
    """Side of the square floor in metres."""
    obstacle_size: float
    """Side of each cube in metres."""
    obstacles: np.ndarray
    """Cube centres, float64 (N, 2)."""
    goal: np.ndarray
    """Goal cylinder centre, float64 (2,)."""
    goal_radius: float
    start: np.ndarray
    """Start pose (x, y, yaw), float64 (3,)."""
    wall_thickness: float

    @property
    def obstacle_boxes(self) -> np.ndarray:
        """Cube footprints as (xmin, ymin, xmax, ymax) rows, (N, 4)."""
        half = self.obstacle_size / 2
        return np.concatenate([self.obstacles - half, self.obstacles + half], axis=1).reshape(-1, 4)

    @property
    def wall_boxes(self) -> np.ndarray:
        """The four boundary walls as (xmin, ymin, xmax, ymax) rows, just outside the floor."""
        h, t = self.size / 2, self.wall_thickness
        return np.array([
            [-h - t, -h - t, -h, h + t],  # west
            [h, -h - t, h + t, h + t],  # east
            [-h, -h - t, h, -h],  # south
            [-h, h, h, h + t],  # north
        ])

    @property
    def start_goal_distance(self) -> float:
        return float(np.hypot(*(self.goal - self.start[:2])))

    def to_dict(self) -> dict[str, Any]:
        return {
            "size": self.size,
            "obstacle_size": self.obstacle_size,
            "obstacles": self.obstacles.tolist(),
            "goal": self.goal.tolist(),
            "goal_radius": self.goal_radius,
            "start": self.start.tolist(),
            "wall_thickness": self.wall_thickness,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> World:
        """The world that `to_dict` gave; ValueError (naming the field) for anything else: it may be a stranger's."""
        if not isinstance(data, dict):
            raise ValueError("a world is a JSON object")
        missing = [key for key in _WORLD_FIELDS if key not in data]
        if missing:
            raise ValueError(f"the world has no {missing[0]!r}")
        most = int(SIM_LIMITS["world.num_obstacles"][0])
        if isinstance(data["obstacles"], list) and len(data["obstacles"]) > most:
            raise ValueError(f"the world has {len(data['obstacles'])} obstacles, more than any task's {most}")
        arrays = {}
        for key in _WORLD_FIELDS:
            try:
                arrays[key] = np.asarray(data[key], dtype=np.float64)
            except (TypeError, ValueError, OverflowError):
                raise ValueError(f"the world's {key!r} is not numbers") from None
        for key, shape in _WORLD_FIELDS.items():
            value = arrays[key]
            if shape is not None and value.shape != shape:
                raise ValueError(f"the world's {key!r} has shape {value.shape}, not {shape}")
            if not np.isfinite(value).all():
                raise ValueError(f"the world's {key!r} is not finite")
        obstacles = arrays["obstacles"]
        if obstacles.ndim != 2 or obstacles.shape[1] != 2:
            if obstacles.size:
                raise ValueError(f"the world's 'obstacles' has shape {obstacles.shape}, not (N, 2)")
            obstacles = obstacles.reshape(0, 2)
        for key in ("size", "obstacle_size", "goal_radius"):
            if arrays[key] <= 0:
                raise ValueError(f"the world's {key!r} is {float(arrays[key])}, not positive")
        return cls(
            size=float(arrays["size"]),
            obstacle_size=float(arrays["obstacle_size"]),
            obstacles=obstacles,
            goal=arrays["goal"],
            goal_radius=float(arrays["goal_radius"]),
            start=arrays["start"],
            wall_thickness=float(arrays["wall_thickness"]),
        )


# Each field of a stored world and its shape (None: the obstacle list, (N, 2)).
_WORLD_FIELDS: dict[str, tuple[int, ...] | None] = {
    "size": (), "obstacle_size": (), "obstacles": None, "goal": (2,), "goal_radius": (), "start": (3,),
    "wall_thickness": (),
}


def generate_world(config: WorldConfig, rng: np.random.Generator) -> World:
    """Draw start, goal and cubes from `rng`; raises `WorldGenerationError` when impossible."""
    start_xy, goal = _draw_start_and_goal(config, rng)
    yaw = rng.uniform(-math.pi, math.pi)
    obstacles = _draw_obstacles(config, start_xy, goal, rng)
    return World(
        size=config.size,
        obstacle_size=config.obstacle_size,
        obstacles=obstacles,
        goal=goal,
        goal_radius=config.goal_radius,
        start=np.array([start_xy[0], start_xy[1], yaw]),
        wall_thickness=config.wall_thickness,
    )


def _draw_start_and_goal(config: WorldConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    lim = config.size / 2 - config.spawn_margin
    farthest = math.sqrt(2) * 2 * lim  # corner to corner of the spawn square
    if config.min_start_goal_distance > farthest:
        raise WorldGenerationError(
            f"start-goal distance >= {config.min_start_goal_distance:g} m is impossible in a "
            f"{config.size:g} m map with {config.spawn_margin:g} m spawn margin (at most {farthest:.2f} m)"
        )
    for _ in range(_DRAWS_PER_OBJECT * 10):
        start, goal = rng.uniform(-lim, lim, size=2), rng.uniform(-lim, lim, size=2)
        if np.hypot(*(goal - start)) >= config.min_start_goal_distance:
            return start, goal
    raise WorldGenerationError(
        f"could not draw a start and goal >= {config.min_start_goal_distance:g} m apart in a "
        f"{config.size:g} m map (the distance is at the edge of what fits; lower it)"
    )


def _draw_obstacles(
    config: WorldConfig, start: np.ndarray, goal: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    n, side = config.num_obstacles, config.obstacle_size
    if n == 0:
        return np.zeros((0, 2))
    fill = n * side * side / (config.size * config.size)
    if fill > _MAX_FILL:
        raise WorldGenerationError(
            f"{n} cubes of {side:g} m cover {fill:.0%} of a {config.size:g} m map "
            f"(at most {_MAX_FILL:.0%}); use fewer cubes or a larger map"
        )
    lim = config.size / 2 - side / 2
    keep_out = np.stack([start, goal])  # (2, 2)
    keep_out_gap = np.array([config.clearance, config.clearance + config.goal_radius])
    placed: list[np.ndarray] = []
    for _ in range(n * _DRAWS_PER_OBJECT):
        centre = rng.uniform(-lim, lim, size=2)
        box = np.concatenate([centre - side / 2, centre + side / 2])[None, :]
        if np.any(distance_to_boxes(keep_out, box) < keep_out_gap):
            continue
        # Cubes do not overlap each other (touching faces are allowed).
        if placed and np.max(np.abs(np.asarray(placed) - centre), axis=1).min() < side:
            continue
        placed.append(centre)
        if len(placed) == n:
            return np.asarray(placed)
    raise WorldGenerationError(
        f"could not place {n} non-overlapping {side:g} m cubes clear of start and goal in a "
        f"{config.size:g} m map after {n * _DRAWS_PER_OBJECT} draws; use fewer cubes"
    )


def seeded_world(config: WorldConfig, seed: int) -> World:
    """The world `NavEnv.reset(seed=seed)` draws, without a simulator (tests hold the two equal)."""
    from gymnasium.utils.seeding import np_random

    rng, _ = np_random(seed)
    return generate_world(config, rng)

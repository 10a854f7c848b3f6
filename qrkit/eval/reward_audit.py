"""Does a task's reward pay for reaching the goal? Returns of reference drivers on held-out worlds.

A reward reading is learnable only if the behaviour it is meant to teach earns more than doing
nothing. For a task config this module drives the same seeded worlds with:

- `still`: the robot never moves (Table I's v = ω = 0) from its start, which may lie inside a
  penalty zone; an agent that gives up in open space earns 0;
- `scripted`: the lidar go-to-goal baseline (`qrkit.rollout.policies.ScriptedPolicy`), an ordinary route;
- `oracle-direct`: a grid planner that sees the whole world and takes the shortest route on which
  the body keeps clear of every box;
- `oracle-clear`: the same planner charging each metre inside an obstacle's penalty zone as
  `_CLEAR_WEIGHT` metres, so it detours around the zones wherever a detour exists;

and reports each driver's discounted and undiscounted return, its steps per success, and the
share of the floor that lies under the obstacle penalty.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from qrkit.config import SimConfig
from qrkit.errors import ConfigError
from qrkit.rollout.policies import ScriptedPolicy
from qrkit.seeding import episode_seed
from qrkit.sim.geometry import distance_to_boxes, wrap_angle
from qrkit.sim.kinematics import arc_poses
from qrkit.sim.world import World

if TYPE_CHECKING:  # pybullet loads only when an audit runs
    from qrkit.sim.env import NavEnv

DRIVERS = ("still", "scripted", "oracle-direct", "oracle-clear")
_CELL = 0.25
"""Planner grid cell side (m)."""
_BODY_MARGIN = 0.1
"""The planner keeps the body's reach plus this (m) from every box; the follower half of it."""
_CLEAR_WEIGHT = 20.0
"""`oracle-clear` counts a metre inside a penalty zone as this many metres."""
_LOOKAHEAD = 1.5
"""The follower steers for the route point this far (m) ahead of the nearest one."""
_MAX_CELLS = 400
"""Planner cells along a side at most (a 100 m world): memory and time grow with its square."""


@dataclass
class DriverSummary:
    driver: str
    episodes: int
    success_rate: float
    collision_rate: float
    discounted_return: float
    """Mean over all episodes of sum_t gamma^t r_t."""
    undiscounted_return: float
    success_discounted_return: float
    """Mean discounted return of the successful episodes (nan without any)."""
    success_undiscounted_return: float
    negative_share: float
    """Share of successful episodes whose discounted return is below 0, what standing still in open
    space earns: a success that pays less teaches an agent to stop."""
    steps_per_success: float
    obstacle_charges_per_success: float
    """Mean number of steps on which the obstacle term was charged, over successes."""
    unplanned: int
    """Worlds on which the planner found no route (the oracles then head straight for the goal)."""


AUDIT_FORMAT, AUDIT_VERSION = "qrkit-reward-audit", 1


@dataclass
class AuditResult:
    config: SimConfig
    gamma: float
    episodes: int
    seed: int
    penalised_floor: dict[str, float]
    """Share of the floor within `reward.obstacle_distance` of cubes, of walls, and of either."""
    drivers: list[DriverSummary]


def write_audit(path: str | Path, result: AuditResult) -> None:
    """`result` as JSON with its resolved config, replacing `path` atomically."""
    import dataclasses
    import json

    import qrkit
    from qrkit.files import write_atomically

    data = {"format": AUDIT_FORMAT, "format_version": AUDIT_VERSION, "qrkit_version": qrkit.__version__,
            "config": result.config.to_dict(), "gamma": result.gamma, "episodes": result.episodes,
            "seed": result.seed, "penalised_floor": result.penalised_floor,
            "drivers": [{key: None if value != value else value  # NaN (no successes) is not JSON
                         for key, value in dataclasses.asdict(summary).items()} for summary in result.drivers]}
    write_atomically(Path(path), (json.dumps(data, indent=2, allow_nan=False) + "\n").encode())


def audit_reward(config: SimConfig, episodes: int, seed: int, gamma: float = 0.99,
                 on_episode: Callable[[str, int], None] | None = None) -> AuditResult:
    """Drive every driver of `DRIVERS` on the worlds of `episode_seed(seed, k)`, k < episodes."""
    from qrkit.sim import NavEnv  # pybullet, only when an audit runs

    if not 0 <= gamma <= 1:  # NaN too
        raise ConfigError(f"gamma: must be within [0, 1], got {gamma!r}")
    still_action = _still_action(config)
    if config.world.size / _CELL > _MAX_CELLS:
        raise ConfigError(f"world.size: the audit's planner covers worlds up to {_MAX_CELLS * _CELL:g} m, "
                          f"got {config.world.size:g}")
    env = NavEnv(config)
    scripted = ScriptedPolicy(config)
    runs: dict[str, list[tuple[str, float, float, int, int, bool]]] = {name: [] for name in DRIVERS}
    shares = []
    try:
        for k in range(episodes):
            world_seed = episode_seed(seed, k)
            for name in DRIVERS:
                observation, _ = env.reset(seed=world_seed)
                assert env.world is not None  # set by reset()
                planned = True
                if name == "still":
                    act = lambda _obs: still_action  # noqa: E731
                elif name == "scripted":
                    act = scripted.act
                else:
                    weight = 0.0 if name == "oracle-direct" else _CLEAR_WEIGHT
                    follower = RouteFollower(config, env.world, weight)
                    planned = follower.planned
                    # mypy infers no lambda with a default argument (it binds this world's follower), nor
                    # narrows env.last_record inside one (reset() set it)
                    act = lambda _obs, f=follower: f.act(env.last_record.pose)  # type: ignore[misc, union-attr]  # noqa: E731
                runs[name].append((*_drive(env, act, observation, gamma), planned))
                if on_episode is not None:
                    on_episode(name, k)
            assert env.world is not None  # set by reset()
            shares.append(penalised_floor(config, env.world))
    finally:
        env.close()
    return AuditResult(
        config=config, gamma=gamma, episodes=episodes, seed=seed,
        penalised_floor={key: float(np.mean([s[key] for s in shares])) for key in shares[0]},
        drivers=[_summarise(name, runs[name]) for name in DRIVERS],
    )


def penalised_floor(config: SimConfig, world: World) -> dict[str, float]:
    """Share of the floor (sampled on the planner grid) within the obstacle zone of cubes, walls, either."""
    points = _grid_points(world.size)
    reach = config.reward.obstacle_distance
    cubes = _clearance(points, world.obstacle_boxes) < reach
    walls = _clearance(points, world.wall_boxes) < reach
    counted = cubes | walls if config.reward.walls_are_obstacles else cubes
    return {"cubes": float(cubes.mean()), "walls": float(walls.mean()), "counted": float(counted.mean())}


class RouteFollower:
    """Plans a grid route from the start to the goal over the whole world, then follows it with
    the task's actions, each step taking the action whose two-period arc ends nearest a point
    `_LOOKAHEAD` ahead on the route while the body keeps clear of every box."""

    def __init__(self, config: SimConfig, world: World, zone_weight: float):
        self._actions = np.asarray(config.robot.actions, dtype=np.float64)
        self._period = config.robot.control_period
        self._reach = 0.5 * math.hypot(config.robot.length, config.robot.width)
        self._boxes = np.concatenate([world.obstacle_boxes, world.wall_boxes])
        reward_boxes = self._boxes if config.reward.walls_are_obstacles else world.obstacle_boxes
        route = plan_route(world, self._boxes, reward_boxes, self._reach + _BODY_MARGIN,
                           config.reward.obstacle_distance, zone_weight)
        self.planned = route is not None
        self.route = route if route is not None else np.stack([world.start[:2], world.goal])
        self._index = 0

    def act(self, pose: np.ndarray) -> int:
        position = pose[:2]
        window = self.route[self._index:self._index + 40]
        self._index += int(np.argmin(np.hypot(*(window - position).T)))
        along = np.cumsum(np.r_[0.0, np.hypot(*np.diff(self.route[self._index:], axis=0).T)])
        target = self.route[self._index + int(np.searchsorted(along, _LOOKAHEAD).clip(max=len(along) - 1))]
        times = np.linspace(0.0, 2 * self._period, 9)[1:]
        best, best_score = None, math.inf
        for action, (v, omega) in enumerate(self._actions):
            arc = arc_poses(pose, v, omega, times)
            if distance_to_boxes(arc[:, :2], self._boxes).min() <= self._reach + _BODY_MARGIN / 2:
                continue
            score = math.hypot(*(arc[-1, :2] - target))
            if score < best_score - 1e-9:
                best, best_score = action, score
        if best is not None:
            return best
        bearing = wrap_angle(math.atan2(target[1] - pose[1], target[0] - pose[0]) - pose[2])
        spins = [i for i, (v, w) in enumerate(self._actions) if v == 0 and w != 0] or [0]
        return max(spins, key=lambda i: self._actions[i, 1] * bearing)


def plan_route(world: World, blocking_boxes: np.ndarray, zone_boxes: np.ndarray, body_clearance: float,
               zone_distance: float, zone_weight: float) -> np.ndarray | None:
    """Cheapest 8-connected grid route (cell centres, (K, 2)) from the start to the goal cell, or
    None when the boxes wall the goal off.

    Cells whose centre is within `body_clearance` of a blocking box are impassable; a move into a
    cell within `zone_distance` of a zone box costs (1 + zone_weight) × its length.
    """
    n = int(round(world.size / _CELL))
    points = _grid_points(world.size)
    free = (_clearance(points, blocking_boxes) >= body_clearance).reshape(n, n)
    cost = 1.0 + zone_weight * (_clearance(points, zone_boxes) < zone_distance).reshape(n, n)
    start, goal = (_cell_of(xy, world.size, n) for xy in (world.start[:2], world.goal))
    free[start] = free[goal] = True
    best = np.full((n, n), np.inf)
    parent = np.full((n, n, 2), -1, dtype=np.int64)
    best[start] = 0.0
    queue = [(0.0, start)]
    moves = [(di, dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    while queue:
        total, (i, j) = heapq.heappop(queue)
        if (i, j) == goal:
            break
        if total > best[i, j]:
            continue
        for di, dj, length in moves:
            a, b = i + di, j + dj
            if 0 <= a < n and 0 <= b < n and free[a, b] and free[i, b] and free[a, j]:
                candidate = total + length * cost[a, b]
                if candidate < best[a, b]:
                    best[a, b] = candidate
                    parent[a, b] = (i, j)
                    heapq.heappush(queue, (candidate, (a, b)))
    if not math.isfinite(best[goal]):
        return None
    cells = [goal]
    while cells[-1] != start:
        cells.append(tuple(parent[cells[-1]]))
    centres = (np.array(cells[::-1], dtype=np.float64) + 0.5) * _CELL - world.size / 2
    return np.concatenate([centres, world.goal[None]])


def _clearance(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """`distance_to_boxes` a block of points at a time, so memory stays bounded for any box count."""
    block = max(1, 2 ** 22 // max(len(boxes), 1))
    return np.concatenate([distance_to_boxes(points[i:i + block], boxes) for i in range(0, len(points), block)])


def _grid_points(size: float) -> np.ndarray:
    """Centres of the planner grid's cells, row i along x, column j along y → (n * n, 2)."""
    n = int(round(size / _CELL))
    axis = (np.arange(n) + 0.5) * _CELL - size / 2
    xs, ys = np.meshgrid(axis, axis, indexing="ij")
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def _cell_of(xy: np.ndarray, size: float, n: int) -> tuple[int, int]:
    i, j = (int(np.clip((c + size / 2) // _CELL, 0, n - 1)) for c in xy)
    return i, j


def _still_action(config: SimConfig) -> int:
    for action, (v, omega) in enumerate(config.robot.actions):
        if v == 0 and omega == 0:
            return action
    raise ConfigError("robot.actions: the audit's 'still' driver needs a (0, 0) action to stand still with")


def _drive(env: NavEnv, act: Callable[[dict[str, np.ndarray]], int],
          observation: dict[str, np.ndarray], gamma: float) -> tuple[str, float, float, int, int]:
    """(outcome, discounted return, undiscounted return, steps, obstacle charges) of one episode."""
    discounted = undiscounted = 0.0
    charges = 0
    record = env.last_record
    assert record is not None  # set by reset()
    while not (record.terminated or record.truncated):
        observation, reward, *_ = env.step(act(observation))
        record = env.last_record
        assert record is not None
        discounted += gamma ** (record.step - 1) * reward
        undiscounted += reward
        charges += record.reward_terms["obstacle"] != 0.0
    assert record.outcome is not None  # the episode has ended
    return record.outcome, discounted, undiscounted, record.step, charges


def _summarise(name: str, runs: list[tuple[str, float, float, int, int, bool]]) -> DriverSummary:
    successes = [run for run in runs if run[0] == "success"]

    def mean(values: Iterable[float]) -> float:
        values = list(values)
        return float(np.mean(values)) if values else math.nan

    return DriverSummary(
        driver=name,
        episodes=len(runs),
        success_rate=mean(run[0] == "success" for run in runs),
        collision_rate=mean(run[0] == "collision" for run in runs),
        discounted_return=mean(run[1] for run in runs),
        undiscounted_return=mean(run[2] for run in runs),
        success_discounted_return=mean(run[1] for run in successes),
        success_undiscounted_return=mean(run[2] for run in successes),
        negative_share=mean(run[1] < 0 for run in successes),
        steps_per_success=mean(run[3] for run in successes),
        obstacle_charges_per_success=mean(run[4] for run in successes),
        unplanned=sum(not run[5] for run in runs),
    )

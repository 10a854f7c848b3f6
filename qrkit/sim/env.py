"""`NavEnv`: the paper's navigation task as a Gymnasium environment (registered as qrkit/Nav-v0)."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from qrkit.config import SimConfig, preset, stored_sim_config
from qrkit.sim.geometry import cos_sin, distance_to_boxes, wrap_angle
from qrkit.sim.kinematics import arc_poses, substep_times
from qrkit.sim.lidar import Lidar
from qrkit.sim.records import StepRecord
from qrkit.sim.reward import TERMS, reward_terms, total_reward
from qrkit.sim.scene import Scene
from qrkit.sim.sensors import SENSORS, stack_lookback
from qrkit.sim.world import World, generate_world


class NavEnv(gym.Env):
    """A car drives to a goal cylinder among cube obstacles, from camera, lidar and goal state.

    ## Action space
    `Discrete(len(config.robot.actions))`: id k holds (v, ω) = actions[k] for one control period
    (default Table I of the paper: ids 0–10 are the paper's actions 1–11).

    ## Observation space
    `Dict`:
    - `image`: uint8 (frame_stack, H, W), the last grayscale camera frames, oldest first;
    - `scan`: float32 (beams,), lidar ranges in [range_min, range_max];
    - `goal`: float32 (2,), distance to the goal centre (m) and angle from heading to the goal
      direction (rad, counter-clockwise positive, in [-pi, pi]).

    ## Rewards
    Table II, term by term in `info["reward_terms"]` (see `qrkit.sim.reward`): -1 on entering the
    1.5 m zone of a cube (or on every step in it, `reward.obstacle_mode`), 0.1 × progress to the
    goal, -0.01 × change of (v, ω), +20 on success, and a collision penalty.

    ## Episode end
    Terminated on success (centre within 1 m of the goal) or collision (the body touches a cube or
    wall); truncated after `episode.max_steps` steps. Along each arc the episode ends at the first
    of these events, and the robot stops there.

    ## Info
    `pose`, `twist`, `reward_terms`, `outcome` (None, "success", "collision", "timeout"),
    `path_length`, `step`, `sim_time_ns`; `env.last_record` holds the full `StepRecord`.

    ## Rendering
    `render_mode="rgb_array"`: `render()` returns a top-down map (walls, cubes and their penalty
    reach, goal and success ring, path, lidar hits, the robot) beside the camera frame, uint8 RGB
    (400, 800, 3). `metadata["render_fps"]` is the control rate, so videos play in sim time.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, config: SimConfig | dict[str, Any] | None = None, preset_name: str | None = None,
                 render_mode: str | None = None):
        if config is not None and preset_name is not None:
            raise ValueError("pass either config or preset_name, not both")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: qrkit renders {', '.join(self.metadata['render_modes'])}")
        self.render_mode = render_mode
        if isinstance(config, dict):  # a spec's kwargs (a Minari dataset's) hold the config as plain data
            config = stored_sim_config(config)
        self.config = (config if config is not None else preset(preset_name or "paper")).validate()
        cfg = self.config
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / cfg.robot.control_period}
        self.actions = np.asarray(cfg.robot.actions, dtype=np.float64)
        self.action_space = spaces.Discrete(len(self.actions))
        self.observation_space = spaces.Dict({sensor.key: sensor.space(cfg) for sensor in SENSORS.values()})
        self._scene = Scene(cfg)
        self._lidar = Lidar(cfg.lidar)
        self._reach = 0.5 * math.hypot(cfg.robot.length, cfg.robot.width)
        self.world: World | None = None
        self.last_record: StepRecord | None = None

    # -- Gymnasium API -------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """New world from `self.np_random`; `options={"world": World}` replays a given world."""
        super().reset(seed=seed)
        world = (options or {}).get("world") or generate_world(self.config.world, self.np_random)
        self.world = world
        self._scene.load(world)
        self._sensed_boxes = np.concatenate([world.obstacle_boxes, world.wall_boxes])
        self._reward_boxes = self._sensed_boxes if self.config.reward.walls_are_obstacles else world.obstacle_boxes
        self._pose = world.start.copy()
        self._clearance = self._obstacle_clearance()  # the obstacle term compares it with the next step's
        self._twist = (0.0, 0.0)
        self._step = 0
        self._path_length = 0.0
        self._frames: np.ndarray | None = None  # the frame stack, built by _observation
        self._trail = [self._pose.copy()]
        record = self._observe(action=-1, terms=dict.fromkeys(TERMS, 0.0), outcome=None)
        return self._observation(record), self._info(record)

    def step(self, action: int | np.integer) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self.world is None or self.last_record is None:
            raise RuntimeError("call reset() before step()")
        if self.last_record.terminated or self.last_record.truncated:
            raise RuntimeError("the episode has ended; call reset()")
        action = int(action)
        if not 0 <= action < len(self.actions):
            raise ValueError(f"action {action} outside [0, {len(self.actions) - 1}]")
        cfg = self.config
        v, omega = (float(c) for c in self.actions[action])
        times = substep_times(v, omega, cfg.robot.control_period, cfg.robot.collision_step, self._reach)
        poses = arc_poses(self._pose, v, omega, times)
        end, outcome = self._first_event(poses)
        previous_distance = self._goal_distance(self._pose)  # float64: the observation's is float32
        previous_clearance = self._clearance
        self._pose = poses[end]
        self._trail.append(self._pose.copy())
        self._path_length += abs(v) * float(times[end])
        self._clearance = self._obstacle_clearance()
        self._step += 1
        previous_twist, self._twist = self._twist, (v, omega)
        if outcome is None and self._step >= cfg.episode.max_steps:
            outcome = "timeout"
        terms = reward_terms(
            cfg.reward,
            previous_obstacle_clearance=previous_clearance,
            obstacle_clearance=self._clearance,
            previous_goal_distance=previous_distance,
            goal_distance=self._goal_distance(self._pose),
            previous_twist=previous_twist,
            twist=self._twist,
            success=outcome == "success",
            collision=outcome == "collision",
        )
        record = self._observe(action=action, terms=terms, outcome=outcome)
        return self._observation(record), record.reward, record.terminated, record.truncated, self._info(record)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("NavEnv.render() without a render_mode: pass render_mode='rgb_array'")
            return None
        if self.world is None or self.last_record is None:
            raise RuntimeError("call reset() before render()")
        from qrkit.sim.render import render_frame

        record = self.last_record
        angles = record.pose[2] + self._lidar.beam_angles
        hits = record.pose[:2] + record.scan[:, None] * np.stack(cos_sin(angles), axis=1)
        return render_frame(self.config, self.world, record, self._trail,
                            hits[record.scan < self.config.lidar.range_max])

    def close(self) -> None:
        self._scene.close()

    # -- internals ---------------------------------------------------------------------------

    def _first_event(self, poses: np.ndarray) -> tuple[int, str | None]:
        """Index of the sub-pose where the step ends and why: success wins a tie with collision."""
        assert self.world is not None  # set by reset()
        goal = self.world.goal
        reached = np.hypot(poses[:, 0] - goal[0], poses[:, 1] - goal[1]) < self.config.reward.goal_distance
        success_at = int(np.argmax(reached)) if reached.any() else None
        collision_at = self._scene.first_collision(poses if success_at is None else poses[:success_at])
        if collision_at is not None:
            return collision_at, "collision"
        if success_at is not None:
            return success_at, "success"
        return len(poses) - 1, None

    def _obstacle_clearance(self) -> float:
        """Distance from the robot centre to the nearest obstacle the reward counts."""
        return float(distance_to_boxes(self._pose[None, :2], self._reward_boxes)[0])

    def _goal_distance(self, pose: np.ndarray) -> float:
        assert self.world is not None  # set by reset()
        return float(math.hypot(self.world.goal[0] - pose[0], self.world.goal[1] - pose[1]))

    def _observe(self, *, action: int, terms: dict[str, float], outcome: str | None) -> StepRecord:
        pose = np.array([self._pose[0], self._pose[1], wrap_angle(self._pose[2])])
        self._pose = pose  # keep yaw bounded over long episodes
        self._scene.place_robot(pose)
        frame = self._scene.render(pose)
        assert self.world is not None  # set by reset()
        goal = self.world.goal
        bearing = wrap_angle(math.atan2(goal[1] - pose[1], goal[0] - pose[0]) - pose[2])
        record = StepRecord(
            step=self._step,
            sim_time_ns=round(self._step * self.config.robot.control_period * 1e9),
            pose=pose,
            twist=self._twist,
            action=action,
            frame=frame,
            scan=self._lidar.scan(pose, self._sensed_boxes, goal, self.world.goal_radius),
            goal=np.array([self._goal_distance(pose), bearing], dtype=np.float32),
            reward=total_reward(terms),
            reward_terms=terms,
            terminated=outcome in ("success", "collision"),
            truncated=outcome == "timeout",
            outcome=outcome,
            path_length=self._path_length,
        )
        self.last_record = record
        return record

    def _observation(self, record: StepRecord) -> dict[str, np.ndarray]:
        stack = self.config.camera.frame_stack
        if self._frames is None:  # the last `stack` frames, newest last; those before the episode are never read
            self._frames = np.repeat(record.frame[None], stack, axis=0)
        else:
            self._frames = np.concatenate([self._frames[1:], record.frame[None]])
        image = self._frames[stack - 1 - stack_lookback(stack, np.array([record.step]))[0]]  # a copy
        return {"image": image, "scan": record.scan.copy(), "goal": record.goal.copy()}

    @staticmethod
    def _info(record: StepRecord) -> dict[str, Any]:
        return {
            "pose": record.pose.copy(),
            "twist": record.twist,
            "reward_terms": dict(record.reward_terms),
            "outcome": record.outcome,
            "path_length": record.path_length,
            "step": record.step,
            "sim_time_ns": record.sim_time_ns,
        }

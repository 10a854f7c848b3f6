"""Env steps/s against the raw PyBullet sensor floor, measured side by side on the same scenes.

The floor is what any PyBullet env of this task pays per step at least: one 180-ray
`rayTestBatch` and one 80×80 TinyRenderer `getCameraImage` of the same world (cubes, walls, goal
and a floor body), at the same poses the env visited. The env's figure includes everything:
kinematics, collision checks, reward, frame stacking and resets.

    python bench/bench_env.py [--steps 3000] [--preset paper] [--repeats 3]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from qrkit.sim import NavEnv
from qrkit.sim.bullet import pybullet as p
from qrkit.train.config import task_preset


def run_env(env: NavEnv, steps: int, seed: int):
    """Time `steps` env steps under a seeded random policy; return (seconds, scenes visited)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    scenes = [(env.world, [])]
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        scenes[-1][1].append(info["pose"])
        if terminated or truncated:
            env.reset()
            scenes.append((env.world, []))
    return time.perf_counter() - start, scenes


def build_raw_scene(client: int, world, config) -> None:
    def box(center, half, rgba):
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=client)
        p.createMultiBody(0, col, vis, center, physicsClientId=client)

    s = world.obstacle_size / 2
    for x, y in world.obstacles:
        box([x, y, s], [s, s, s], [0.12, 0.12, 0.12, 1])
    h = config.world.wall_height / 2
    for xmin, ymin, xmax, ymax in world.wall_boxes:
        box([(xmin + xmax) / 2, (ymin + ymax) / 2, h], [(xmax - xmin) / 2, (ymax - ymin) / 2, h], [0.45, 0.45, 0.5, 1])
    half = world.size / 2 + world.wall_thickness
    box([0, 0, -0.01], [half, half, 0.01], [0.55, 0.55, 0.55, 1])  # the floor
    g = config.world.goal_height
    col = p.createCollisionShape(p.GEOM_CYLINDER, radius=world.goal_radius, height=g, physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_CYLINDER, radius=world.goal_radius, length=g, rgbaColor=[1, 0.85, 0, 1],
                              physicsClientId=client)
    p.createMultiBody(0, col, vis, [world.goal[0], world.goal[1], g / 2], physicsClientId=client)


def run_floor(scenes, config) -> tuple[float, int]:
    """Time one rayTestBatch + one getCameraImage per visited pose; return (seconds, steps)."""
    cam, lidar = config.camera, config.lidar
    beams = np.linspace(math.radians(lidar.angle_min_deg), math.radians(lidar.angle_max_deg), lidar.beams)
    projection = p.computeProjectionMatrixFOV(cam.fov_deg, cam.width / cam.height, cam.near, cam.far)
    elapsed, steps = 0.0, 0
    for world, poses in scenes:
        client = p.connect(p.DIRECT)
        build_raw_scene(client, world, config)
        start = time.perf_counter()
        for x, y, yaw in poses:
            angles = yaw + beams
            directions = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
            origin = np.array([x, y, lidar.mount_height])
            p.rayTestBatch((origin + lidar.range_min * directions).tolist(),
                           (origin + lidar.range_max * directions).tolist(), physicsClientId=client)
            eye = [x + 0.25 * math.cos(yaw), y + 0.25 * math.sin(yaw), cam.mount_height]
            target = [eye[0] + math.cos(yaw), eye[1] + math.sin(yaw), cam.mount_height]
            view = p.computeViewMatrix(eye, target, [0, 0, 1], physicsClientId=client)
            p.getCameraImage(cam.width, cam.height, view, projection, renderer=p.ER_TINY_RENDERER,
                             flags=p.ER_NO_SEGMENTATION_MASK, shadow=0, physicsClientId=client)
        elapsed += time.perf_counter() - start
        steps += len(poses)
        p.disconnect(client)
    return elapsed, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--repeats", type=int, default=3, help="alternating rounds; the best of each is kept")
    args = parser.parse_args()
    config = task_preset(args.preset)
    env = NavEnv(config)
    best_env, best_floor = math.inf, math.inf
    for round_ in range(args.repeats):
        env_seconds, scenes = run_env(env, args.steps, seed=round_)
        floor_seconds, floor_steps = run_floor(scenes, config)
        best_env = min(best_env, env_seconds / args.steps)
        best_floor = min(best_floor, floor_seconds / floor_steps)
    env.close()
    print(f"preset {args.preset}: {args.steps} steps x {args.repeats} rounds (best per-step time of each)")
    print(f"  env (full observation, resets included): {1 / best_env:8.0f} steps/s  ({best_env * 1e3:.3f} ms/step)")
    print(f"  raw sensor floor (rayTestBatch + 80x80 TinyRenderer): {1 / best_floor:8.0f} steps/s  "
          f"({best_floor * 1e3:.3f} ms/step)")
    print(f"  ratio env / floor: {best_floor / best_env:.2f}x  (goal >= 1.5x)")


if __name__ == "__main__":
    main()

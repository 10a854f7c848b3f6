"""The top-down map of one world: walls, cubes with the obstacle term's reach, goal and start.

Everything here is static and in world coordinates (metres, x east, y north). Rerun's 2D views put
y down, so the map root carries a transform that flips y for display only: the stored points stay
the world's own, which is what a reader of the recording (or a test) compares against.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from qrkit.config import SimConfig
from qrkit.sim.world import World
from qrkit.view import style

# Segments per quarter circle in the drawn rings: smooth at any zoom the map is looked at.
_ARC_SEGMENTS = 12
Y_UP = rr.Transform3D(scale=[1.0, -1.0, 1.0])


def circle(centre: np.ndarray, radius: float) -> np.ndarray:
    """A closed polyline around `centre`, (4 * _ARC_SEGMENTS + 1, 2)."""
    angles = np.linspace(0.0, 2 * np.pi, 4 * _ARC_SEGMENTS + 1)
    return centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def rounded_box(box: np.ndarray, reach: float) -> np.ndarray:
    """The closed outline of every point within `reach` of the (xmin, ymin, xmax, ymax) box.

    That set is the box grown by `reach` with quarter circles at the corners, so a ring drawn this
    way is exactly where the obstacle term starts to apply.
    """
    xmin, ymin, xmax, ymax = box
    corners = [((xmax, ymin), -0.5 * np.pi), ((xmax, ymax), 0.0), ((xmin, ymax), 0.5 * np.pi),
               ((xmin, ymin), np.pi)]
    arcs = []
    for (cx, cy), start in corners:
        angles = start + np.linspace(0.0, 0.5 * np.pi, _ARC_SEGMENTS + 1)
        arcs.append(np.stack([cx + reach * np.cos(angles), cy + reach * np.sin(angles)], axis=1))
    outline = np.concatenate(arcs)
    return np.concatenate([outline, outline[:1]])


def draw_world(rec: rr.RecordingStream, root: str, world: World, config: SimConfig) -> None:
    """Log the static map of `world` under `{root}/map`."""
    reach = config.reward.obstacle_distance
    half = world.size / 2
    rec.log(f"{root}/map", Y_UP, static=True)
    walls = world.wall_boxes
    rec.log(f"{root}/map/walls", rr.Boxes2D(mins=walls[:, :2], sizes=walls[:, 2:] - walls[:, :2],
                                             colors=[style.WALL], radii=[0.03]), static=True)
    cubes = world.obstacle_boxes
    rec.log(f"{root}/map/cubes", rr.Boxes2D(mins=cubes[:, :2], sizes=cubes[:, 2:] - cubes[:, :2],
                                             colors=[style.CUBE], radii=[0.04]), static=True)
    rings = [rounded_box(box, reach) for box in cubes]
    if config.reward.walls_are_obstacles and reach < half:
        # Inside the walls, the term applies within `reach` of the floor's edge: a square inset by it.
        inner = half - reach
        rings.append(np.array([[-inner, -inner], [inner, -inner], [inner, inner], [-inner, inner], [-inner, -inner]]))
    if rings:
        # Thin and see-through: where the rings of neighbouring cubes overlap they must not hide the paths.
        labels = [""] * len(cubes) + ([f"walls' reach ({reach:g} m)"] if len(rings) > len(cubes) else [])
        rec.log(f"{root}/map/influence", rr.LineStrips2D(rings, colors=[(*style.INFLUENCE, 120)], radii=[0.01],
                                                         labels=labels, show_labels=len(rings) > len(cubes)),
                static=True)
    rec.log(f"{root}/map/goal", rr.Points2D([world.goal], radii=[world.goal_radius], colors=[style.GOAL],
                                            labels=["goal"]), static=True)
    rec.log(f"{root}/map/goal_zone", rr.LineStrips2D([circle(world.goal, config.reward.goal_distance)],
                                                     colors=[style.GOAL_ZONE], radii=[0.02]), static=True)
    _draw_scene_3d(rec, f"{root}/scene", world, config)
    x, y, yaw = world.start
    rec.log(f"{root}/map/start", rr.Arrows2D(origins=[[x, y]], vectors=[[0.6 * np.cos(yaw), 0.6 * np.sin(yaw)]],
                                             colors=[style.START], radii=[0.03], labels=["start"]), static=True)


def _draw_scene_3d(rec: rr.RecordingStream, root: str, world: World, config: SimConfig) -> None:
    """The same world in 3D, as PyBullet builds it: walls and cubes as solid boxes, the goal cylinder."""
    walls = world.wall_boxes
    height = config.world.wall_height
    rec.log(f"{root}/walls", rr.Boxes3D(mins=np.column_stack([walls[:, :2], np.zeros(len(walls))]),
                                        sizes=np.column_stack([walls[:, 2:] - walls[:, :2], np.full(len(walls),
                                                                                                    height)]),
                                        colors=[style.WALL], fill_mode="solid"), static=True)
    cubes = world.obstacle_boxes
    if len(cubes):
        side = world.obstacle_size
        rec.log(f"{root}/cubes", rr.Boxes3D(mins=np.column_stack([cubes[:, :2], np.zeros(len(cubes))]),
                                            sizes=np.column_stack([cubes[:, 2:] - cubes[:, :2], np.full(len(cubes),
                                                                                                        side)]),
                                            colors=[style.CUBE], fill_mode="solid"), static=True)
    goal_height = config.world.goal_height
    rec.log(f"{root}/goal", rr.Cylinders3D(lengths=[goal_height], radii=[world.goal_radius],
                                           centers=[[*world.goal, goal_height / 2]], colors=[style.GOAL],
                                           fill_mode="solid", labels=["goal"]), static=True)

"""`NavEnv.render()` for `render_mode="rgb_array"`: a top-down map beside the camera frame.

The map shows walls, cubes with the reach of the obstacle penalty, the goal with its success ring,
the path so far, the lidar hits and the robot's body; the camera panel is the newest grayscale
frame, scaled to the map's height. Drawn with OpenCV (a core dependency), so videos need nothing
else (`gymnasium.wrappers.RecordVideo`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike

from qrkit.config import SimConfig
from qrkit.sim.records import StepRecord
from qrkit.sim.world import World

PANEL = 400
"""Height and map width in pixels."""
# RGB colours
_FLOOR, _WALL, _CUBE, _ZONE = (255, 255, 255), (60, 60, 60), (120, 120, 120), (238, 232, 213)
_GOAL, _RING, _PATH, _ROBOT, _HIT = (76, 175, 80), (170, 215, 170), (0, 114, 178), (213, 94, 0), (204, 121, 167)
_LABEL = (255, 255, 0)  # yellow reads on every gray of the camera frame


def render_frame(config: SimConfig, world: World, record: StepRecord, trail: list[np.ndarray],
                 scan_points: np.ndarray) -> np.ndarray:
    """(PANEL, 2 * PANEL, 3) uint8 RGB: the map, then the camera."""
    status = f"step {record.step}, reward {record.reward:+.2f}" + (f", {record.outcome}" if record.outcome else "")
    return np.hstack([_map(config, world, record, trail, scan_points), _camera(record.frame, status)])


def _map(config: SimConfig, world: World, record: StepRecord, trail: list[np.ndarray],
         scan_points: np.ndarray) -> np.ndarray:
    extent = world.size + 2 * world.wall_thickness
    scale = (PANEL - 8) / extent

    def px(xy: ArrayLike) -> np.ndarray:  # metres → pixel centres, y up, at 1/16 px (OpenCV's shift=4)
        xy = np.asarray(xy, dtype=np.float64)
        u = 4 + (xy[..., 0] + extent / 2) * scale
        v = 4 + (extent / 2 - xy[..., 1]) * scale
        return np.round(np.stack([u, v], axis=-1) * 16).astype(np.int32)

    def box(image: np.ndarray, centre: tuple[float, float], half: float, colour: tuple[int, int, int],
            half_y: float | None = None) -> None:
        x, y = centre
        half_y = half if half_y is None else half_y
        cv2.rectangle(image, tuple(px((x - half, y + half_y))), tuple(px((x + half, y - half_y))), colour, -1,
                      cv2.LINE_AA, shift=4)

    image = np.full((PANEL, PANEL, 3), 255, np.uint8)
    h, t = world.size / 2, world.wall_thickness
    reach, half = config.reward.obstacle_distance, world.obstacle_size / 2
    for x, y in world.obstacles:  # the penalty's reach (a rounded square), first, so the cubes sit on top
        box(image, (x, y), half + reach, _ZONE, half)
        box(image, (x, y), half, _ZONE, half + reach)
        for cx in (x - half, x + half):
            for cy in (y - half, y + half):
                cv2.circle(image, tuple(px((cx, cy))), round(reach * scale * 16), _ZONE, -1, cv2.LINE_AA, shift=4)
    for x, y in world.obstacles:
        box(image, (x, y), world.obstacle_size / 2, _CUBE)
    for sign in (-1, 1):  # the walls, over the zones that reach past them
        box(image, (sign * (h + t / 2), 0), t / 2, _WALL, h + t)
        box(image, (0, sign * (h + t / 2)), h + t, _WALL, t / 2)
    goal = tuple(px(world.goal))
    cv2.circle(image, goal, round(config.reward.goal_distance * scale * 16), _RING, 2, cv2.LINE_AA, shift=4)
    cv2.circle(image, goal, round(world.goal_radius * scale * 16), _GOAL, -1, cv2.LINE_AA, shift=4)
    if len(trail) > 1:
        cv2.polylines(image, [px(np.asarray(trail)[:, :2]).reshape(-1, 1, 2)], False, _PATH, 2, cv2.LINE_AA,
                      shift=4)
    for point in px(scan_points):
        cv2.circle(image, tuple(point), 2 * 16, _HIT, -1, cv2.LINE_AA, shift=4)
    x, y, yaw = record.pose
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [(x + c * dx - s * dy, y + s * dx + c * dy) for dx, dy in
               ((config.robot.length / 2, config.robot.width / 2), (-config.robot.length / 2, config.robot.width / 2),
                (-config.robot.length / 2, -config.robot.width / 2), (config.robot.length / 2,
                                                                      -config.robot.width / 2))]
    cv2.fillPoly(image, [px(corners).reshape(-1, 1, 2)], _ROBOT, cv2.LINE_AA, shift=4)
    nose = (x + c * config.robot.length, y + s * config.robot.length)
    cv2.line(image, tuple(px((x, y))), tuple(px(nose)), _ROBOT, 2, cv2.LINE_AA, shift=4)
    return image


def _camera(frame: np.ndarray, status: str) -> np.ndarray:
    scaled = cv2.resize(frame, (PANEL, PANEL), interpolation=cv2.INTER_NEAREST)
    image = np.repeat(scaled[:, :, None], 3, axis=2)
    for text, y in (("camera", 20), (status, PANEL - 12)):
        cv2.putText(image, text, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _LABEL, 1, cv2.LINE_AA)
    return image

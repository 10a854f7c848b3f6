"""The PyBullet side of the world: bodies, contact-based collision checks and the camera.

One `Scene` owns one headless (p.DIRECT) physics client. Bodies are created once and moved for
each new world, so body ids, draw order and therefore images are identical between runs. The robot
is kinematic: it is placed at each pose, never stepped through dynamics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from qrkit.config import SimConfig
from qrkit.sim.bullet import pybullet as p
from qrkit.sim.colours import CUBE_RGBA, FLOOR_GRAY, GOAL_RGBA, ROBOT_RGBA, SKY_GRAY, WALL_RGBA
from qrkit.sim.geometry import distance_to_boxes
from qrkit.sim.world import World

_LIGHT = {"lightAmbientCoeff": 1.0, "lightDiffuseCoeff": 0.0, "lightSpecularCoeff": 0.0, "shadow": 0}
# A contact counts as a collision only when the shapes interpenetrate by more than this (m);
# Bullet reports touching shapes at distance ~0 with tiny negative noise.
_PENETRATION = 1e-4


class Scene:
    def __init__(self, config: SimConfig):
        self._config = config
        self._client = p.connect(p.DIRECT)
        robot = config.robot
        self._reach = 0.5 * math.hypot(robot.length, robot.width)
        self._robot = self._create_box((robot.length / 2, robot.width / 2, robot.height / 2), ROBOT_RGBA, mass=1.0)
        world = config.world
        goal_col = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=world.goal_radius, height=world.goal_height, physicsClientId=self._client
        )
        goal_vis = p.createVisualShape(
            p.GEOM_CYLINDER, radius=world.goal_radius, length=world.goal_height, rgbaColor=GOAL_RGBA,
            physicsClientId=self._client,
        )
        self._goal = p.createMultiBody(0, goal_col, goal_vis, [0, 0, world.goal_height / 2],
                                       physicsClientId=self._client)
        # Reaching the goal is success, never a collision.
        p.setCollisionFilterPair(self._robot, self._goal, -1, -1, 0, physicsClientId=self._client)
        self._cubes: list[int] = []
        self._walls: list[int] = []
        self._wall_meshes: list[int] = []
        self._wall_mesh_boxes = np.zeros((0, 4))
        self._wall_key: tuple[float, float] | None = None
        self._collision_boxes = np.zeros((0, 4))
        # Everything the camera can see, with its footprint (xmin, ymin, xmax, ymax) and colour.
        self._drawn_bodies: list[int] = []
        self._drawn_rgba: list[tuple] = []
        self._drawn_boxes = np.zeros((0, 4))
        self._shown: np.ndarray = np.zeros(0, dtype=bool)
        camera = config.camera
        self._tan_half_fov = math.tan(math.radians(camera.fov_deg) / 2) * camera.width / camera.height
        self._projection = p.computeProjectionMatrixFOV(camera.fov_deg, camera.width / camera.height, camera.near,
                                                        camera.far)
        # Nothing is drawn where the renderer leaves the far-plane depth: sky above the horizon,
        # floor below. Painting the flat floor this way costs nothing, while rendering it as a
        # body would triple the render time.
        self._background = np.full((camera.height, camera.width), SKY_GRAY, dtype=np.uint8)
        self._background[camera.height // 2 :] = FLOOR_GRAY

    @property
    def client(self) -> int:
        return self._client

    @property
    def robot_id(self) -> int:
        return self._robot

    def close(self) -> None:
        if self._client >= 0:
            p.disconnect(self._client)
            self._client = -1

    def load(self, world: World) -> None:
        """Move the bodies to `world` (creating or removing cubes and walls as needed)."""
        cube_half = world.obstacle_size / 2
        while len(self._cubes) > len(world.obstacles):
            p.removeBody(self._cubes.pop(), physicsClientId=self._client)
        while len(self._cubes) < len(world.obstacles):
            self._cubes.append(self._create_box((cube_half,) * 3, CUBE_RGBA))
        for body, (x, y) in zip(self._cubes, world.obstacles):
            p.resetBasePositionAndOrientation(body, [x, y, cube_half], [0, 0, 0, 1], physicsClientId=self._client)
        if self._wall_key != (world.size, world.wall_thickness):
            self._build_walls(world)
        height = self._config.world.goal_height
        p.resetBasePositionAndOrientation(
            self._goal, [world.goal[0], world.goal[1], height / 2], [0, 0, 0, 1], physicsClientId=self._client
        )
        self._collision_boxes = np.concatenate([world.obstacle_boxes, world.wall_boxes])
        r = world.goal_radius
        goal_box = np.array([[world.goal[0] - r, world.goal[1] - r, world.goal[0] + r, world.goal[1] + r]])
        self._drawn_bodies = [*self._cubes, *self._wall_meshes, self._goal]
        self._drawn_rgba = [CUBE_RGBA] * len(self._cubes) + [WALL_RGBA] * len(self._wall_meshes) + [GOAL_RGBA]
        self._drawn_boxes = np.concatenate([world.obstacle_boxes, self._wall_mesh_boxes, goal_box])
        # Start each world with everything drawn; `_cull` hides what is out of view from here.
        for body, rgba in zip(self._drawn_bodies, self._drawn_rgba):
            p.changeVisualShape(body, -1, rgbaColor=rgba, physicsClientId=self._client)
        self._shown = np.ones(len(self._drawn_bodies), dtype=bool)

    def first_collision(self, poses: np.ndarray) -> int | None:
        """Index of the first pose (K, 3) at which the robot body touches a cube or wall, else None."""
        # Analytic broad phase: only poses whose centre is within the body's reach of a box can
        # touch it; PyBullet's contacts decide for those.
        near = distance_to_boxes(poses[:, :2], self._collision_boxes) <= self._reach + 1e-3
        for index in np.flatnonzero(near):
            self.place_robot(poses[index])
            p.performCollisionDetection(physicsClientId=self._client)
            contacts = p.getContactPoints(bodyA=self._robot, physicsClientId=self._client)
            if any(c[8] < -_PENETRATION for c in contacts):
                return int(index)
        return None

    def place_robot(self, pose: np.ndarray) -> None:
        x, y, yaw = (float(c) for c in pose)
        orientation = [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
        p.resetBasePositionAndOrientation(
            self._robot, [x, y, self._config.robot.height / 2], orientation, physicsClientId=self._client
        )

    def render(self, pose: np.ndarray) -> np.ndarray:
        """The forward camera's grayscale image (H, W) uint8 from the car's nose at `pose`."""
        camera = self._config.camera
        x, y, yaw = (float(c) for c in pose)
        c, s = math.cos(yaw), math.sin(yaw)
        nose = self._config.robot.length / 2
        eye = [x + nose * c, y + nose * s, camera.mount_height]
        target = [eye[0] + c, eye[1] + s, camera.mount_height]
        self._cull(eye[0], eye[1], c, s)
        view = p.computeViewMatrix(eye, target, [0, 0, 1], physicsClientId=self._client)
        _, _, rgba, depth, _ = p.getCameraImage(
            camera.width, camera.height, view, self._projection,
            renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
            **_LIGHT, physicsClientId=self._client,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(camera.height, camera.width, 4)
        gray = cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY)
        empty = np.asarray(depth).reshape(camera.height, camera.width) >= 1.0
        gray[empty] = self._background[empty]
        return gray

    def _cull(self, x: float, y: float, cos_yaw: float, sin_yaw: float) -> None:
        """Hide (alpha 0) what lies wholly outside the view frustum.

        TinyRenderer transforms and clips every triangle in the world, visible or not, and skips
        only invisible shapes: hiding the ~80 % of cubes out of view halves the render time, and
        the image is unchanged (tested against an unculled render).
        """
        camera = self._config.camera
        corners_x = self._drawn_boxes[:, [0, 2, 2, 0]] - x  # (D, 4)
        corners_y = self._drawn_boxes[:, [1, 1, 3, 3]] - y
        ahead = corners_x * cos_yaw + corners_y * sin_yaw
        left = -corners_x * sin_yaw + corners_y * cos_yaw
        side = ahead * self._tan_half_fov
        outside = (
            (ahead < camera.near).all(axis=1)
            | (ahead > camera.far).all(axis=1)
            | (left > side).all(axis=1)
            | (-left > side).all(axis=1)
        )
        for index in np.flatnonzero(outside == self._shown):
            rgba = (0.0, 0.0, 0.0, 0.0) if self._shown[index] else self._drawn_rgba[index]
            p.changeVisualShape(self._drawn_bodies[index], -1, rgbaColor=rgba, physicsClientId=self._client)
        self._shown = ~outside  # type: ignore[assignment]  # numpy's stubs: .all(axis=1) may be a scalar

    def _create_box(self, half_extents: Sequence[float], rgba: Sequence[float], mass: float = 0.0) -> int:
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_extents, physicsClientId=self._client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba, physicsClientId=self._client)
        return p.createMultiBody(mass, col, vis, [0, 0, half_extents[2]], physicsClientId=self._client)

    def _build_walls(self, world: World) -> None:
        for body in self._walls:
            p.removeBody(body, physicsClientId=self._client)
        height = self._config.world.wall_height
        self._walls = []
        for xmin, ymin, xmax, ymax in world.wall_boxes:  # collision only: drawn by the mesh below
            half = ((xmax - xmin) / 2, (ymax - ymin) / 2, height / 2)
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self._client)
            centre = [(xmin + xmax) / 2, (ymin + ymax) / 2, height / 2]
            body = p.createMultiBody(0, col, -1, centre, physicsClientId=self._client)
            # A body without a visual shape is drawn from its collision shape, in white.
            p.changeVisualShape(body, -1, rgbaColor=(0.0, 0.0, 0.0, 0.0), physicsClientId=self._client)
            self._walls.append(body)
        for body in self._wall_meshes:
            p.removeBody(body, physicsClientId=self._client)
        self._wall_meshes, boxes = [], []
        for vertices, indices, normals, box in _inner_wall_meshes(world.size / 2, height):
            vis = p.createVisualShape(
                p.GEOM_MESH, vertices=vertices, indices=indices, normals=normals, rgbaColor=WALL_RGBA,
                physicsClientId=self._client,
            )
            self._wall_meshes.append(p.createMultiBody(0, -1, vis, [0, 0, 0], physicsClientId=self._client))
            boxes.append(box)
        self._wall_mesh_boxes = np.asarray(boxes)
        self._wall_key = (world.size, world.wall_thickness)


# The camera only ever sees the walls' inner faces. TinyRenderer pays for every pixel a triangle's
# screen bounds cover, and a 30 m wall face partly behind the camera covers the whole screen, so
# the faces are drawn as short panels: the same picture for ~25 % less render time (bench/).
_WALL_PANEL = 2.0


def _inner_wall_meshes(half: float, height: float) -> list[tuple[list, list, list, list]]:
    """Per wall side: vertices, triangle indices, normals and the footprint box of its inner face."""
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    meshes = []
    for k in range(4):
        (x0, y0), (x1, y1) = corners[k], corners[(k + 1) % 4]
        inward = [-(y1 - y0) / (2 * half), (x1 - x0) / (2 * half), 0.0]  # corners run counter-clockwise
        panels = max(1, math.ceil(2 * half / _WALL_PANEL))
        vertices: list[list[float]] = []
        indices: list[int] = []
        normals: list[list[float]] = []
        for j in range(panels):
            a = (x0 + (x1 - x0) * j / panels, y0 + (y1 - y0) * j / panels)
            b = (x0 + (x1 - x0) * (j + 1) / panels, y0 + (y1 - y0) * (j + 1) / panels)
            base = len(vertices)
            vertices += [[a[0], a[1], 0.0], [b[0], b[1], 0.0], [b[0], b[1], height], [a[0], a[1], height]]
            normals += [inward] * 4
            indices += [base + 3, base + 2, base, base + 2, base + 1, base]  # front face inward
        box = [min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)]
        meshes.append((vertices, indices, normals, box))
    return meshes

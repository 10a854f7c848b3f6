"""Planar geometry on axis-aligned boxes and one circle: distances and analytic ray casting.

Every obstacle in the world is an axis-aligned box (cubes, walls) standing on the floor and taller
than the lidar plane, and the goal is an upright cylinder, so the lidar reduces to exact 2D ray
casting, faster than PyBullet's `rayTestBatch`. Tested against it: the same body is hit on every
beam and >= 99 % of beams agree within 1 mm; the rest are beams where Bullet's ray stops up to ~1 cm
short of the true surface (mostly the cylinder and near corners), and there the analytic range
agrees with Bullet's exact `getClosestPoints` within 1 mm.
Boxes are rows of (xmin, ymin, xmax, ymax).

Trigonometry goes through libm (`math`), element by element, never numpy's ufuncs: numpy picks its
sin, cos and arctan2 kernels per CPU (its own SIMD code on AVX-512 machines, libm's elsewhere), which
round differently in the last bit, and a pose off by one bit makes another file. With libm a seed
gives the same trajectory, scan and log on every x86-64 CPU (`cos_sin`, `wrap_angle`, `wrap_angles`).
"""

from __future__ import annotations

import math

import numpy as np

_NO_HIT = np.inf


def cos_sin(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of each angle (radians), with libm: the same bits on every CPU (see above)."""
    flat = np.asarray(angles, dtype=np.float64).ravel().tolist()
    shape = np.shape(angles)
    return (np.fromiter(map(math.cos, flat), np.float64, len(flat)).reshape(shape),
            np.fromiter(map(math.sin, flat), np.float64, len(flat)).reshape(shape))


def wrap_angles(angles: np.ndarray) -> np.ndarray:
    """Each angle wrapped into [-pi, pi], with libm."""
    flat = np.asarray(angles, dtype=np.float64).ravel().tolist()
    return np.fromiter((wrap_angle(a) for a in flat), np.float64, len(flat)).reshape(np.shape(angles))


def distances_to_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point (P, 2) to each box (B, 4), 0 inside → (P, B)."""
    px = points[:, 0:1]  # (P, 1)
    py = points[:, 1:2]
    dx = np.maximum(np.maximum(boxes[:, 0] - px, px - boxes[:, 2]), 0.0)  # (P, B)
    dy = np.maximum(np.maximum(boxes[:, 1] - py, py - boxes[:, 3]), 0.0)
    return np.sqrt(dx * dx + dy * dy)


def distance_to_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point (P, 2) to the nearest box, 0 inside → (P,)."""
    if len(boxes) == 0:
        return np.full(len(points), np.inf)
    return distances_to_boxes(points, boxes).min(axis=1)


def cast_rays(
    origin: np.ndarray,
    angles: np.ndarray,
    boxes: np.ndarray,
    circle_center: np.ndarray,
    circle_radius: float,
) -> np.ndarray:
    """Distance along each ray from `origin` (2,) at world `angles` (R,) to the first hit → (R,).

    Rays that hit nothing give +inf. The origin must lie outside every box and the circle.
    """
    dx, dy = cos_sin(angles)  # (R,)
    ox, oy = float(origin[0]), float(origin[1])
    # Slab method. An exactly axis-parallel ray would divide by zero: a huge inverse gives the
    # same answer because the origin never lies exactly on a slab plane of a box it can see.
    with np.errstate(divide="ignore"):
        inv_x = np.where(dx != 0.0, 1.0 / dx, 1e300)[:, None]  # (R, 1)
        inv_y = np.where(dy != 0.0, 1.0 / dy, 1e300)[:, None]
    tx1 = (boxes[:, 0] - ox) * inv_x  # (R, B)
    tx2 = (boxes[:, 2] - ox) * inv_x
    ty1 = (boxes[:, 1] - oy) * inv_y
    ty2 = (boxes[:, 3] - oy) * inv_y
    t_near = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))  # entry distance
    t_far = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))  # exit distance
    hits = (t_near <= t_far) & (t_near > 0.0)
    box_t = np.where(hits, t_near, _NO_HIT).min(axis=1) if len(boxes) else np.full(len(angles), _NO_HIT)
    # Ray–circle: |o + t d - c|^2 = r^2 with |d| = 1.
    ocx, ocy = ox - float(circle_center[0]), oy - float(circle_center[1])
    b = dx * ocx + dy * ocy  # (R,)
    disc = b * b - (ocx * ocx + ocy * ocy - circle_radius * circle_radius)
    circle_t = -b - np.sqrt(np.maximum(disc, 0.0))
    circle_t = np.where((disc >= 0.0) & (circle_t > 0.0), circle_t, _NO_HIT)
    return np.minimum(box_t, circle_t)


def wrap_angle(angle: float) -> float:
    """Angle wrapped into [-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))

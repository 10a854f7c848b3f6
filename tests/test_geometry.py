"""Analytic planar geometry: ray casting and box distances, and agreement with PyBullet's rays."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from qrkit.sim.geometry import cast_rays, distance_to_boxes, distances_to_boxes, wrap_angle

FAR_CIRCLE = (np.array([1000.0, 1000.0]), 0.5)  # a goal circle no test ray comes near


def cast(origin, angles, boxes, circle=FAR_CIRCLE):
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return cast_rays(np.asarray(origin, float), np.atleast_1d(np.asarray(angles, float)), boxes, *circle)


# -- cast_rays ---------------------------------------------------------------------------------


def test_box_straight_ahead():
    assert cast([0, 0], 0.0, [[2.0, -0.5, 3.0, 0.5]])[0] == 2.0


def test_box_straight_behind_along_negative_x():
    assert cast([0, 0], math.pi, [[-3.0, -0.5, -2.0, 0.5]])[0] == pytest.approx(2.0, abs=1e-12)


def test_box_along_y_axis():
    assert cast([0, 0], math.pi / 2, [[-0.5, 2.0, 0.5, 3.0]])[0] == pytest.approx(2.0, abs=1e-12)
    assert cast([0, 0], -math.pi / 2, [[-0.5, -4.0, 0.5, -1.5]])[0] == pytest.approx(1.5, abs=1e-12)


def test_ray_missing_box_gives_inf():
    box = [[2.0, -0.5, 3.0, 0.5]]
    d = cast([0, 0], [math.pi, math.pi / 2, -math.pi / 2, 0.5], box)
    assert np.all(np.isinf(d))


def test_oblique_ray_hits_face():
    # 45 degrees onto the face x = 1 of a tall box: distance sqrt(2).
    d = cast([0, 0], math.pi / 4, [[1.0, -5.0, 2.0, 5.0]])[0]
    assert d == pytest.approx(math.sqrt(2), abs=1e-12)


def test_origin_to_the_side():
    box = [[2.0, -0.5, 3.0, 0.5]]
    # Straight ahead from (0, 3) passes above the box.
    assert np.isinf(cast([0, 3], 0.0, box)[0])
    # Aimed at the box centre (2.5, 0): enters through the top face y = 0.5 at s = 5/6 of the way.
    angle = math.atan2(-3.0, 2.5)
    assert cast([0, 3], angle, box)[0] == pytest.approx(5 / 6 * math.hypot(2.5, 3.0), abs=1e-12)


def test_nearest_box_wins_and_box_behind_ignored():
    boxes = [[5.0, -1, 6, 1], [2.0, -1, 3, 1], [-3.0, -1, -2, 1]]
    assert cast([0, 0], 0.0, boxes)[0] == pytest.approx(2.0, abs=1e-12)


def test_circle_hit_straight_and_oblique():
    centre, r = np.array([5.0, 0.0]), 1.0
    assert cast([0, 0], 0.0, [], (centre, r))[0] == pytest.approx(4.0, abs=1e-12)
    phi = 0.1  # perpendicular offset 5 sin(phi) < 1: hits at 5 cos(phi) - sqrt(1 - 25 sin^2 phi)
    expected = 5 * math.cos(phi) - math.sqrt(1 - 25 * math.sin(phi) ** 2)
    assert cast([0, 0], phi, [], (centre, r))[0] == pytest.approx(expected, abs=1e-12)
    # Misses (offset > r) and behind.
    assert np.isinf(cast([0, 0], 0.3, [], (centre, r))[0])
    assert np.isinf(cast([0, 0], math.pi, [], (centre, r))[0])


def test_circle_versus_box_nearest():
    centre, r = np.array([4.0, 0.0]), 0.5
    assert cast([0, 0], 0.0, [[6.0, -1, 7, 1]], (centre, r))[0] == pytest.approx(3.5, abs=1e-12)
    assert cast([0, 0], 0.0, [[2.0, -1, 3, 1]], (centre, r))[0] == pytest.approx(2.0, abs=1e-12)


def test_vectorised_equals_one_by_one():
    rng = np.random.default_rng(0)
    boxes = np.concatenate([rng.uniform(-8, 6, (12, 2)), np.zeros((12, 2))], axis=1)
    boxes[:, 2:] = boxes[:, :2] + rng.uniform(0.3, 2.0, (12, 2))
    circle = (np.array([0.5, 4.0]), 0.7)
    origin = np.array([9.0, -9.0])
    angles = rng.uniform(-math.pi, math.pi, 50)
    together = cast(origin, angles, boxes, circle)
    alone = np.array([cast(origin, a, boxes, circle)[0] for a in angles])
    np.testing.assert_array_equal(together, alone)
    assert np.isfinite(together).any()


def test_empty_boxes():
    assert np.isinf(cast([0, 0], [0.0, 1.0], np.zeros((0, 4)))).all()


# -- distances to boxes ------------------------------------------------------------------------


def test_distance_inside_is_zero_and_faces_are_axis_distances():
    box = np.array([[1.0, 2.0, 3.0, 5.0]])
    points = np.array([[2.0, 3.0], [1.0, 2.0], [0.0, 3.0], [4.5, 4.0], [2.0, 1.0], [2.5, 7.0]])
    np.testing.assert_allclose(distance_to_boxes(points, box), [0.0, 0.0, 1.0, 1.5, 1.0, 2.0], atol=1e-15)


def test_distance_in_corner_region_is_euclidean():
    box = np.array([[1.0, 2.0, 3.0, 5.0]])
    points = np.array([[0.0, 0.0], [6.0, 9.0], [-2.0, 6.0], [4.0, 1.0]])
    expected = [math.hypot(1, 2), math.hypot(3, 4), math.hypot(3, 1), math.hypot(1, 1)]
    np.testing.assert_allclose(distance_to_boxes(points, box), expected, rtol=1e-15)


def test_distance_to_nearest_of_several_and_matrix_shape():
    boxes = np.array([[1.0, -1, 2, 1], [-5.0, -1, -4, 1], [0.0, 10, 1, 11]])
    points = np.array([[0.0, 0.0], [-6.0, 0.0], [0.5, 12.0]])
    matrix = distances_to_boxes(points, boxes)
    assert matrix.shape == (3, 3)
    np.testing.assert_allclose(matrix[0], [1.0, 4.0, 10.0])
    np.testing.assert_allclose(distance_to_boxes(points, boxes), [1.0, 1.0, 1.0])


def test_distance_with_no_boxes_is_inf():
    assert np.isinf(distance_to_boxes(np.zeros((2, 2)), np.zeros((0, 4)))).all()


def test_wrap_angle():
    for a, expected in [(0.0, 0.0), (3 * math.pi / 2, -math.pi / 2), (-3 * math.pi / 2, math.pi / 2),
                        (2 * math.pi + 0.25, 0.25), (-7.0, -7.0 + 2 * math.pi)]:
        assert wrap_angle(a) == pytest.approx(expected, abs=1e-12)
    assert abs(wrap_angle(math.pi)) == pytest.approx(math.pi)


# -- analytic lidar against PyBullet --------------------------------------------------------
#
# PyBullet's `rayTestBatch` casts rays against convex shapes with Bullet's subsimplex convex cast,
# which stops once the ray point is within ~1 cm of the surface: on a small share of beams (well
# under 1 %) it reports a hit up to a few centimetres short of the true surface, never beyond it.
# So the comparison is: the same body is hit (or nothing) on every beam; the raw distances agree to
# 1 mm on at least 99 % of the beams; and on every beam the analytic distance agrees to 1 mm with
# the surface crossing that PyBullet's exact closest-point query (`getClosestPoints`) puts on the
# beam, found by bisection around the raw hit.

GRAZE = 2e-3  # beams whose hit lies this close to a box corner, or tangent to the goal, are skipped
_PROBE_RADIUS = 1e-3


def pybullet_ranges(env, pose):
    """(ranges, hit points (R, 2) or nan, hit body ids or -1) from one rayTestBatch at the lidar plane."""
    lidar = env.config.lidar
    angles = pose[2] + env._lidar.beam_angles
    directions = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    origin = np.array([pose[0], pose[1], lidar.mount_height])
    results = p.rayTestBatch(
        (origin + lidar.range_min * directions).tolist(),
        (origin + lidar.range_max * directions).tolist(),
        physicsClientId=env._scene.client,
    )
    ranges = np.full(len(angles), lidar.range_max)
    points = np.full((len(angles), 2), np.nan)
    bodies = np.full(len(angles), -1)
    for i, (body, _link, fraction, position, _normal) in enumerate(results):
        if body >= 0:
            ranges[i] = lidar.range_min + fraction * (lidar.range_max - lidar.range_min)
            points[i] = position[:2]
            bodies[i] = body
    return ranges, points, bodies


def analytic_bodies(env, pose, boxes):
    """The PyBullet body id that the analytic first hit of each beam lies on, or -1."""
    world, scene = env.world, env._scene
    angles = pose[2] + env._lidar.beam_angles
    per_object = [cast_rays(pose[:2], angles, boxes[i : i + 1], *FAR_CIRCLE) for i in range(len(boxes))]
    per_object.append(cast_rays(pose[:2], angles, np.zeros((0, 4)), world.goal, world.goal_radius))
    per_object = np.array(per_object)  # (B + 1, R)
    ids = np.array([*scene._cubes, *scene._walls, scene._goal])
    assert len(ids) == len(per_object)
    nearest = per_object.argmin(axis=0)
    in_range = per_object.min(axis=0) < env.config.lidar.range_max
    return np.where(in_range, ids[nearest], -1)


def surface_crossing(env, body, pose, angle, guess):
    """Where the beam enters `body`, by bisection on PyBullet's signed closest-point distance."""
    client = env._scene.client
    lidar = env.config.lidar
    probe = p.createCollisionShape(p.GEOM_SPHERE, radius=_PROBE_RADIUS, physicsClientId=client)
    origin = np.array([pose[0], pose[1], lidar.mount_height])
    direction = np.array([math.cos(angle), math.sin(angle), 0.0])

    def signed_distance(t):
        points = p.getClosestPoints(bodyA=int(body), bodyB=-1, distance=1.0, collisionShapeB=probe,
                                    collisionShapePositionB=(origin + t * direction).tolist(),
                                    physicsClientId=client)
        return min(c[8] for c in points) + _PROBE_RADIUS if points else 1.0

    lo, hi = max(lidar.range_min, guess - 0.01), guess + 0.06
    assert signed_distance(lo) > 0 > signed_distance(hi), (body, pose, angle, guess)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if signed_distance(mid) > 0 else (lo, mid)
    p.removeCollisionShape(probe, physicsClientId=client)
    return 0.5 * (lo + hi)


def grazing(pose, angles, hit_points, corners, goal, goal_radius):
    """Beams (R,) with a hit point within GRAZE of a box corner or (nearly) tangent to the goal."""
    near_corner = np.zeros(len(angles), dtype=bool)
    for points in hit_points:
        ok = ~np.isnan(points[:, 0])
        d = np.full(len(angles), np.inf)
        if ok.any():
            d[ok] = np.min(np.hypot(points[ok, None, 0] - corners[None, :, 0],
                                    points[ok, None, 1] - corners[None, :, 1]), axis=1)
        near_corner |= d < GRAZE
    rel = goal - pose[:2]
    along = np.cos(angles) * rel[0] + np.sin(angles) * rel[1]
    perpendicular = np.abs(np.cos(angles) * rel[1] - np.sin(angles) * rel[0])
    tangent = (along > 0) & (np.abs(perpendicular - goal_radius) < GRAZE)
    return near_corner | tangent


def clear_poses(env, rng, count):
    world = env.world
    boxes = np.concatenate([world.obstacle_boxes, world.wall_boxes])
    half = world.size / 2
    poses = []
    while len(poses) < count:
        x, y = rng.uniform(-half + 0.4, half - 0.4, 2)
        clear = distance_to_boxes(np.array([[x, y]]), boxes)[0] > env._reach + 0.05
        if clear and math.hypot(x - world.goal[0], y - world.goal[1]) > world.goal_radius + 0.1:
            poses.append(np.array([x, y, rng.uniform(-math.pi, math.pi)]))
    # Also the start pose, and one looking straight along +x (beams parallel to the walls).
    return poses + [world.start.copy(), np.array([world.start[0], world.start[1], 0.0])]


@pytest.mark.parametrize("preset_name,seeds", [("paper", [0, 1, 2]), ("small", [0, 1, 2, 3, 4, 5])])
def test_analytic_lidar_matches_pybullet_raytest(make_env, preset_name, seeds):
    env = make_env(preset_name=preset_name)
    range_max = env.config.lidar.range_max
    rng = np.random.default_rng(1234)
    total = compared = raw_close = refined = 0
    for seed in seeds:
        env.reset(seed=seed)
        world = env.world
        boxes = np.concatenate([world.obstacle_boxes, world.wall_boxes])
        corners = np.concatenate([boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [2, 3]], boxes[:, [0, 3]]])
        # Keep the robot's own body out of the rays' way.
        p.resetBasePositionAndOrientation(env._scene.robot_id, [0, 0, -50], [0, 0, 0, 1],
                                          physicsClientId=env._scene.client)
        for pose in clear_poses(env, rng, 40):
            analytic = env._lidar.scan(pose, boxes, world.goal, world.goal_radius).astype(np.float64)
            bullet, bullet_points, bullet_bodies = pybullet_ranges(env, pose)
            assert env._scene.robot_id not in bullet_bodies
            angles = pose[2] + env._lidar.beam_angles
            unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
            analytic_points = np.where((analytic < range_max)[:, None], pose[None, :2] + analytic[:, None] * unit,
                                       np.nan)
            keep = ~grazing(pose, angles, [bullet_points, analytic_points], corners, world.goal, world.goal_radius)
            total += len(angles)
            compared += int(keep.sum())
            # The same thing (or nothing) is hit.
            np.testing.assert_array_equal(analytic_bodies(env, pose, boxes)[keep], bullet_bodies[keep],
                                          err_msg=f"seed {seed} pose {pose}")
            # The convex cast stops short of the surface, never beyond it.
            error = (analytic - bullet)[keep]
            assert error.min() >= -1e-4, (seed, pose, error.min())
            assert error.max() <= 0.05, (seed, pose, error.max())
            raw_close += int((np.abs(error) <= 1e-3).sum())
            # Where it is off, PyBullet's exact surface along the beam agrees with the analytic range.
            for i in np.flatnonzero(keep & (np.abs(analytic - bullet) > 1e-4)):
                crossing = surface_crossing(env, bullet_bodies[i], pose, angles[i], bullet[i])
                assert abs(crossing - analytic[i]) <= 1e-3, (seed, pose, i, analytic[i], bullet[i], crossing)
                refined += 1
    assert compared >= 0.95 * total, (compared, total)
    assert raw_close >= 0.99 * compared, (raw_close, compared)
    assert refined < 0.05 * compared

"""Lidar ranges, camera images and the goal state on hand-built scenes with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qrkit.config import LidarConfig
from qrkit.sim.colours import FLOOR_GRAY, SKY_GRAY
from qrkit.sim.lidar import Lidar

GOAL_GRAY, CUBE_GRAY, WALL_GRAY = 227, 31, 129


def reset(env, world):
    obs, info = env.reset(seed=0, options={"world": world})
    return obs, info


def room_ranges(pose, half, angles, range_max):
    """Closed-form ranges inside an empty square room [-half, half]^2 from `pose`."""
    x, y, yaw = pose
    world_angles = yaw + angles
    c, s = np.cos(world_angles), np.sin(world_angles)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 1e-12, (half - x) / c, np.where(c < -1e-12, (-half - x) / c, np.inf))
        ty = np.where(s > 1e-12, (half - y) / s, np.where(s < -1e-12, (-half - y) / s, np.inf))
    return np.minimum(np.minimum(tx, ty), range_max)


# -- lidar ------------------------------------------------------------------------------------


def test_beam_layout():
    lidar = Lidar(LidarConfig())
    assert lidar.beam_angles.shape == (180,)
    assert lidar.beam_angles[0] == pytest.approx(-math.pi / 2)
    assert lidar.beam_angles[-1] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(np.diff(lidar.beam_angles), math.pi / 179)


def test_facing_a_wall_at_known_distance(small_env, world_factory):
    # From x = 3 facing +x, the east wall's inner face (x = 5) is D = 2 m ahead.
    obs, _ = reset(small_env, world_factory(start=(3.0, 0.0, 0.0), goal=(-3.0, 0.0)))
    scan = obs["scan"]
    assert scan.dtype == np.float32 and scan.shape == (180,)
    phi = small_env._lidar.beam_angles.astype(np.float64)
    on_wall = 2.0 * np.tan(np.abs(phi)) < 4.9  # beams that meet the east face before the corners
    np.testing.assert_allclose(scan[on_wall], 2.0 / np.cos(phi[on_wall]), rtol=1e-6)
    # The two beams either side of straight ahead (+-0.5 degrees) read D / cos(phi) ~ D.
    centre = np.argsort(np.abs(phi))[:2]
    np.testing.assert_allclose(scan[centre], 2.0 / np.cos(phi[centre]), rtol=1e-6)
    assert np.all(np.abs(scan[centre] - 2.0) < 1e-4)
    # Beams past the corner meet the north / south walls at 5 / |sin(phi)|.
    side = 2.0 * np.tan(np.abs(phi)) > 5.1
    np.testing.assert_allclose(scan[side], 5.0 / np.abs(np.sin(phi[side])), rtol=1e-6)
    np.testing.assert_allclose(scan, room_ranges((3.0, 0.0, 0.0), 5.0, phi, 10.0), rtol=1e-6)


def test_rotated_robot_and_range_max(small_env, world_factory):
    # Facing +y from (0, -3): the north wall is 8 m ahead, so beams beyond 36.9 degrees read the
    # side walls, and none exceeds range_max.
    pose = (0.0, -3.0, math.pi / 2)
    obs, _ = reset(small_env, world_factory(start=pose, goal=(0.0, -4.5)))
    phi = small_env._lidar.beam_angles.astype(np.float64)
    np.testing.assert_allclose(obs["scan"], room_ranges(pose, 5.0, phi, 10.0), rtol=1e-6)
    assert obs["scan"].max() <= 10.0


def test_nothing_in_range_reads_range_max(make_env, world_factory):
    env = make_env(preset_name="paper")
    obs, _ = reset(env, world_factory(size=30.0, goal=(-5.0, 0.0)))  # walls 15 m away
    np.testing.assert_array_equal(obs["scan"], np.float32(10.0))


def test_cube_to_the_left_is_seen_by_positive_angle_beams(small_env, world_factory):
    # Cube [-0.5, 0.5] x [1.5, 2.5]: straight to the left, 1.5 m away.
    obs, _ = reset(small_env, world_factory(goal=(-3.0, -3.0), obstacles=[(0.0, 2.0)]))
    phi = small_env._lidar.beam_angles.astype(np.float64)
    expected = room_ranges((0.0, 0.0, 0.0), 5.0, phi, 10.0)
    hits = (phi > 0) & (np.abs(1.5 / np.tan(phi)) < 0.5)  # beams through the cube's bottom face
    expected[hits] = 1.5 / np.sin(phi[hits])
    assert hits.sum() > 10 and np.all(phi[hits] > math.radians(70))
    np.testing.assert_allclose(obs["scan"], expected, rtol=1e-6)


def test_goal_cylinder_is_seen_by_the_lidar(small_env, world_factory):
    obs, _ = reset(small_env, world_factory(goal=(3.0, 0.0)))
    phi = small_env._lidar.beam_angles.astype(np.float64)
    on_goal = 3.0 * np.abs(np.sin(phi)) < 0.5
    expected = 3.0 * np.cos(phi[on_goal]) - np.sqrt(0.25 - 9.0 * np.sin(phi[on_goal]) ** 2)
    np.testing.assert_allclose(obs["scan"][on_goal], expected, rtol=1e-6)
    assert obs["scan"][on_goal].min() == pytest.approx(2.5, abs=1e-3)


def test_ranges_clip_to_range_min():
    lidar = Lidar(LidarConfig())
    boxes = np.array([[0.05, -1.0, 1.0, 1.0]])  # a face 5 cm ahead, inside range_min
    scan = lidar.scan(np.zeros(3), boxes, np.array([100.0, 100.0]), 0.5)
    assert scan.dtype == np.float32
    np.testing.assert_array_equal(scan[np.abs(lidar.beam_angles) < 1.0], np.float32(0.1))
    assert scan.min() == np.float32(0.1) and scan.max() <= np.float32(10.0)


def test_lidar_config_changes_beams_and_range():
    lidar = Lidar(LidarConfig(beams=5, angle_min_deg=-60, angle_max_deg=60, range_max=3.0))
    np.testing.assert_allclose(lidar.beam_angles, np.radians([-60, -30, 0, 30, 60]))
    boxes = np.array([[2.0, -10.0, 3.0, 10.0]])
    scan = lidar.scan(np.zeros(3), boxes, np.array([100.0, 100.0]), 0.5)
    np.testing.assert_allclose(scan, [3.0, 2 / math.cos(math.radians(30)), 2.0, 2 / math.cos(math.radians(30)), 3.0],
                               rtol=1e-6)


# -- camera -----------------------------------------------------------------------------------


def goal_mask(image):
    return np.abs(image.astype(int) - GOAL_GRAY) <= 2


def test_image_shape_and_dtype(small_env, world_factory):
    obs, _ = reset(small_env, world_factory())
    frame = small_env.last_record.frame
    assert frame.shape == (80, 80) and frame.dtype == np.uint8
    assert obs["image"].shape == (4, 80, 80) and obs["image"].dtype == np.uint8
    assert small_env._scene.render(np.zeros(3)).shape == (80, 80)


def test_goal_straight_ahead_is_in_the_centre_columns(small_env, world_factory):
    obs, _ = reset(small_env, world_factory(goal=(3.0, 0.0)))
    image = obs["image"][-1]
    mask = goal_mask(image)
    columns = np.flatnonzero(mask.any(axis=0))
    # The cylinder (r = 0.5) 2.75 m ahead of the camera spans atan(0.5 / 2.75) ~ 7.4 px each side.
    assert columns.size >= 12
    assert 39 in columns and 40 in columns
    assert columns.min() >= 40 - 10 and columns.max() <= 40 + 10
    assert abs(columns.mean() - 39.5) <= 1.0
    assert image[40, 40] == pytest.approx(GOAL_GRAY, abs=2)
    # Sky at the top, floor at the bottom.
    assert np.all(image[0] == SKY_GRAY) and np.all(image[-1] == FLOOR_GRAY)


def silhouette_columns(dx, dy, radius=0.5, half_width=40):
    """Image column edges (left, right) of an upright cylinder at (dx ahead, dy left) of the camera."""
    bearing = math.atan2(dy, dx)
    half = math.asin(radius / math.hypot(dx, dy))
    return (half_width - half_width * math.tan(bearing + half),
            half_width - half_width * math.tan(bearing - half))


@pytest.mark.parametrize("y", [0.0, 1.5, -1.5, 0.7])
def test_goal_appears_where_its_bearing_says(small_env, world_factory, y):
    obs, _ = reset(small_env, world_factory(goal=(3.0, y)))
    bearing = float(obs["goal"][1])
    assert bearing == pytest.approx(math.atan2(y, 3.0), abs=1e-6)
    columns = np.flatnonzero(goal_mask(obs["image"][-1]).any(axis=0))
    assert columns.size > 0
    left, right = silhouette_columns(3.0 - 0.25, y)  # the camera sits 0.25 m ahead of the centre
    assert abs(columns.min() - left) <= 1.5 and abs(columns.max() + 1 - right) <= 1.5, (columns, left, right)
    if y > 0:
        assert columns.max() < 40  # positive (counter-clockwise) bearing: left half of the image
    elif y < 0:
        assert columns.min() >= 40


def test_goal_behind_is_not_visible(small_env, world_factory):
    obs, _ = reset(small_env, world_factory(goal=(-3.0, 0.0)))
    assert not goal_mask(obs["image"][-1]).any()
    # Turning around (pi in 2 s at w = 1, so 7 steps of 0.5 rad ~ 3.5 rad) brings it back in view.
    seen = False
    for _ in range(7):
        obs, *_ = small_env.step(10)
        seen |= goal_mask(obs["image"][-1]).any()
    assert seen


def test_cube_in_front_renders_dark_and_hides_the_goal(small_env, world_factory):
    obs, _ = reset(small_env, world_factory(goal=(3.0, 0.0), obstacles=[(1.5, 0.0)]))
    image = obs["image"][-1]
    assert np.all(np.abs(image[35:45, 35:45].astype(int) - CUBE_GRAY) <= 2)
    assert not goal_mask(image).any()
    assert image.min() <= CUBE_GRAY + 2


def test_walls_render_in_wall_gray(small_env, world_factory):
    obs, _ = reset(small_env, world_factory(goal=(-3.0, 0.0)))  # facing the east wall, goal behind
    image = obs["image"][-1]
    wall = (image != SKY_GRAY) & (image != FLOOR_GRAY)
    assert wall.sum() > 200
    assert np.all(np.abs(image[wall].astype(int) - WALL_GRAY) <= 2), np.unique(image[wall])
    assert image.max() <= GOAL_GRAY + 2


# -- goal state --------------------------------------------------------------------------------


@pytest.mark.parametrize("start,goal,expected", [
    ((0.0, 0.0, 0.0), (3.0, 0.0), (3.0, 0.0)),
    ((0.0, 0.0, 0.0), (0.0, 3.0), (3.0, math.pi / 2)),  # to the left: counter-clockwise positive
    ((0.0, 0.0, 0.0), (0.0, -3.0), (3.0, -math.pi / 2)),
    ((0.0, 0.0, math.pi / 2), (3.0, 0.0), (3.0, -math.pi / 2)),
    ((1.0, 1.0, 0.0), (-2.0, -3.0), (5.0, math.atan2(-4.0, -3.0))),
    ((0.0, 0.0, 3.0), (-3.0, -0.3), (math.hypot(3.0, 0.3), math.atan2(-0.3, -3.0) - 3.0 + 2 * math.pi)),
])
def test_goal_observation(small_env, world_factory, start, goal, expected):
    obs, _ = reset(small_env, world_factory(start=start, goal=goal))
    assert obs["goal"].dtype == np.float32 and obs["goal"].shape == (2,)
    np.testing.assert_allclose(obs["goal"], np.array(expected, dtype=np.float32), rtol=1e-6, atol=1e-6)
    assert -math.pi <= obs["goal"][1] <= math.pi


def test_goal_observation_tracks_motion(small_env, world_factory):
    obs, _ = reset(small_env, world_factory(goal=(3.0, 3.0)))
    assert obs["goal"][1] == pytest.approx(math.pi / 4, abs=1e-6)
    obs, *_ = small_env.step(10)  # turn left 0.5 rad in place
    assert obs["goal"][1] == pytest.approx(math.pi / 4 - 0.5, abs=1e-6)
    assert obs["goal"][0] == pytest.approx(math.hypot(3, 3), abs=1e-6)
    obs, *_ = small_env.step(2)  # 0.5 m straight ahead
    x, y = 0.5 * math.cos(0.5), 0.5 * math.sin(0.5)
    assert obs["goal"][0] == pytest.approx(math.hypot(3 - x, 3 - y), abs=1e-6)
    assert obs["goal"][1] == pytest.approx(math.atan2(3 - y, 3 - x) - 0.5, abs=1e-6)


# -- one description per sensor (qrkit.sim.sensors) ------------------------------------------------------------


def test_everything_that_reads_a_sensor_agrees_with_its_description(small_env):
    import dataclasses

    from qrkit.agents.agent import build_replay
    from qrkit.agents.config import AgentConfig
    from qrkit.agents.networks import EXTRACTORS
    from qrkit.log.reader import EpisodeLog, Transitions
    from qrkit.log.torch_view import FIELDS
    from qrkit.sim.sensors import SENSORS
    from qrkit.train.prefill import LOG_COLUMNS

    sim = small_env.config
    assert set(small_env.observation_space.spaces) == {sensor.key for sensor in SENSORS.values()}  # Dict sorts them
    observation, _ = small_env.reset(seed=0)
    replay = build_replay(dataclasses.replace(AgentConfig(), replay_size=64, batch_size=8, learning_starts=8), sim,
                          seed=0)
    assert set(EXTRACTORS) == set(SENSORS)
    transition_fields = [field.name for field in dataclasses.fields(Transitions)]
    log_fields = {field.name for field in dataclasses.fields(EpisodeLog)}
    for sensor in SENSORS.values():
        space = small_env.observation_space[sensor.key]
        assert EXTRACTORS[sensor.name].key == sensor.key
        assert space.shape == sensor.shape(sim) == observation[sensor.key].shape and space.dtype == sensor.dtype
        assert space.contains(observation[sensor.key])
        spec = replay.observations[sensor.key]
        assert (spec.shape, spec.dtype, spec.stacked, spec.state_name) == (
            sensor.step_shape(sim), sensor.dtype, sensor.stacked, sensor.column)
        assert LOG_COLUMNS[sensor.key] == sensor.column and sensor.column in log_fields
        assert sensor.key in transition_fields and f"next_{sensor.key}" in transition_fields
    assert list(FIELDS) == transition_fields

"""World generation: constraints over many seeds, determinism, impossible configs, serialisation."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from qrkit.config import WorldConfig, preset
from qrkit.errors import QrkitError, WorldGenerationError
from qrkit.sim import World, generate_world
from qrkit.sim.geometry import distance_to_boxes


def worlds(name, seeds):
    config = preset(name).world
    return config, [generate_world(config, np.random.default_rng(seed)) for seed in seeds]


def check_world(config: WorldConfig, world: World) -> None:
    half = config.size / 2
    n, side = config.num_obstacles, config.obstacle_size
    assert world.size == config.size and world.obstacle_size == side
    assert world.goal_radius == config.goal_radius and world.wall_thickness == config.wall_thickness
    assert world.obstacles.shape == (n, 2) and world.obstacles.dtype == np.float64
    assert world.goal.shape == (2,) and world.start.shape == (3,)
    # Start and goal inside the spawn square, cubes wholly on the floor.
    lim = half - config.spawn_margin
    assert np.all(np.abs(world.start[:2]) <= lim) and np.all(np.abs(world.goal) <= lim)
    assert -math.pi <= world.start[2] <= math.pi
    boxes = world.obstacle_boxes
    assert boxes.shape == (n, 4)
    assert np.all(boxes[:, :2] >= -half) and np.all(boxes[:, 2:] <= half)
    np.testing.assert_allclose(boxes[:, 2:] - boxes[:, :2], side)
    # Start–goal distance.
    assert world.start_goal_distance >= config.min_start_goal_distance
    assert world.start_goal_distance == pytest.approx(float(np.hypot(*(world.goal - world.start[:2]))))
    # Cubes do not overlap (touching is allowed): centres at least one side apart in x or in y.
    if n > 1:
        gaps = np.abs(world.obstacles[:, None, :] - world.obstacles[None, :, :]).max(axis=2)
        gaps[np.arange(n), np.arange(n)] = np.inf
        assert gaps.min() >= side
    # Clearance from the start point and from the goal rim (surface distance to the cube).
    if n:
        assert distance_to_boxes(world.start[None, :2], boxes)[0] >= config.clearance
        assert distance_to_boxes(world.goal[None, :], boxes)[0] >= config.clearance + config.goal_radius


def test_small_worlds_meet_all_constraints():
    config, generated = worlds("small", range(200))
    for world in generated:
        check_world(config, world)


def test_paper_worlds_meet_all_constraints():
    config, generated = worlds("paper", range(50))
    for world in generated:
        check_world(config, world)


def test_constraints_hold_for_a_crowded_custom_config():
    config = dataclasses.replace(preset("small").world, num_obstacles=25, clearance=1.5, min_start_goal_distance=8.0)
    for seed in range(30):
        check_world(config, generate_world(config, np.random.default_rng(seed)))


def test_zero_obstacles():
    config = dataclasses.replace(preset("small").world, num_obstacles=0)
    world = generate_world(config, np.random.default_rng(0))
    assert world.obstacles.shape == (0, 2)
    assert world.obstacle_boxes.shape == (0, 4)
    check_world(config, world)


def assert_same_world(a: World, b: World) -> None:
    for f in dataclasses.fields(World):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype
        else:
            assert x == y


def test_same_seed_same_world():
    config = preset("paper").world
    for seed in (0, 7, 12345):
        assert_same_world(generate_world(config, np.random.default_rng(seed)),
                          generate_world(config, np.random.default_rng(seed)))


def test_different_seeds_different_worlds():
    config = preset("small").world
    generated = [generate_world(config, np.random.default_rng(seed)) for seed in range(20)]
    keys = {json.dumps(w.to_dict()) for w in generated}
    assert len(keys) == 20
    starts = {tuple(w.start) for w in generated}
    assert len(starts) == 20


def test_too_many_cubes_raises_naming_the_problem():
    config = dataclasses.replace(preset("small").world, num_obstacles=60)  # 60 % of a 10 m map
    with pytest.raises(WorldGenerationError) as info:
        generate_world(config, np.random.default_rng(0))
    message = str(info.value)
    assert "60 cubes" in message and "fewer cubes" in message
    assert "\n" not in message
    assert isinstance(info.value, QrkitError)


def test_cubes_that_cannot_be_placed_raise():
    # Under the fill limit but the clearance leaves no room: rejection sampling gives up.
    config = dataclasses.replace(preset("small").world, num_obstacles=40, clearance=4.0, min_start_goal_distance=1.0)
    with pytest.raises(WorldGenerationError, match="could not place 40"):
        generate_world(config, np.random.default_rng(0))


def test_start_goal_distance_beyond_the_diagonal_raises():
    config = dataclasses.replace(preset("small").world, min_start_goal_distance=20.0)  # 10 m map
    with pytest.raises(WorldGenerationError) as info:
        generate_world(config, np.random.default_rng(0))
    message = str(info.value)
    assert "impossible" in message and "20" in message and "10 m map" in message
    # The bound quoted is the spawn square's diagonal: 2 * (5 - 1) * sqrt(2).
    assert f"{2 * 4 * math.sqrt(2):.2f}" in message


def test_start_goal_distance_just_feasible_is_met():
    config = dataclasses.replace(preset("small").world, num_obstacles=0, min_start_goal_distance=9.0)
    for seed in range(20):
        world = generate_world(config, np.random.default_rng(seed))
        assert world.start_goal_distance >= 9.0


def test_env_reset_raises_for_an_impossible_world(make_env, config_factory):
    env = make_env(config=config_factory("small", world={"num_obstacles": 80}))
    with pytest.raises(WorldGenerationError):
        env.reset(seed=0)


def test_world_dict_round_trip():
    config, generated = worlds("paper", [3])
    world = generated[0]
    data = world.to_dict()
    text = json.dumps(data)  # plain JSON data
    again = World.from_dict(json.loads(text))
    assert_same_world(world, again)
    assert again.to_dict() == data
    np.testing.assert_array_equal(again.obstacle_boxes, world.obstacle_boxes)
    np.testing.assert_array_equal(again.wall_boxes, world.wall_boxes)


def test_world_dict_round_trip_without_obstacles(world_factory):
    world = world_factory(obstacles=())
    again = World.from_dict(json.loads(json.dumps(world.to_dict())))
    assert again.obstacles.shape == (0, 2)
    assert_same_world(world, again)


def test_wall_boxes_surround_the_floor(world_factory):
    world = world_factory(size=10.0, wall_thickness=0.2)
    west, east, south, north = world.wall_boxes
    np.testing.assert_array_equal(west, [-5.2, -5.2, -5.0, 5.2])
    np.testing.assert_array_equal(east, [5.0, -5.2, 5.2, 5.2])
    np.testing.assert_array_equal(south, [-5.0, -5.2, 5.0, -5.0])
    np.testing.assert_array_equal(north, [-5.0, 5.0, 5.0, 5.2])
    # Every floor point is outside the walls; points just outside the floor are inside one.
    inside = np.random.default_rng(0).uniform(-4.999, 4.999, (500, 2))
    assert distance_to_boxes(inside, world.wall_boxes).min() > 0
    outside = np.array([[5.1, 0.0], [-5.1, 3.0], [2.0, 5.1], [0.0, -5.1], [5.1, 5.1]])
    np.testing.assert_array_equal(distance_to_boxes(outside, world.wall_boxes), 0.0)


def test_obstacle_boxes(world_factory):
    world = world_factory(obstacles=[(1.0, 2.0), (-3.0, 0.5)], obstacle_size=1.0)
    np.testing.assert_array_equal(world.obstacle_boxes, [[0.5, 1.5, 1.5, 2.5], [-3.5, 0.0, -2.5, 1.0]])

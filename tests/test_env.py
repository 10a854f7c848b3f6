"""The Gymnasium env: spaces, checker, frame stack, info, episode end and frustum culling."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest
from gymnasium.utils.env_checker import check_env

import qrkit  # noqa: F401  (registers qrkit/Nav-v0)
from qrkit.config import PAPER_ACTIONS
from qrkit.sim import NavEnv, StepRecord
from qrkit.sim.geometry import distance_to_boxes
from qrkit.sim.scene import Scene

TABLE_I = [
    (1.0, -1.0), (1.0, -0.5), (1.0, 0.0), (1.0, 0.5), (1.0, 1.0),
    (0.5, -1.0), (0.5, 0.0), (0.5, 1.0),
    (0.0, -1.0), (0.0, 0.0), (0.0, 1.0),
]
INFO_KEYS = {"pose", "twist", "reward_terms", "outcome", "path_length", "step", "sim_time_ns"}


def test_action_table_is_table_one(paper_env, small_env):
    assert [tuple(a) for a in PAPER_ACTIONS] == TABLE_I
    for env in (paper_env, small_env):
        assert isinstance(env.action_space, gym.spaces.Discrete)
        assert env.action_space.n == 11
        np.testing.assert_array_equal(env.actions, np.array(TABLE_I))


@pytest.mark.parametrize("action", range(11))
def test_each_action_holds_its_twist(small_env, world_factory, action):
    small_env.reset(seed=0, options={"world": world_factory(goal=(-4.0, -4.0))})
    _, _, _, _, info = small_env.step(action)
    v, omega = TABLE_I[action]
    assert info["twist"] == (v, omega)
    assert small_env.last_record.action == action
    x, y, yaw = info["pose"]
    t = 0.5
    if omega == 0:
        expected = (v * t, 0.0, 0.0)
    else:
        expected = (v / omega * math.sin(omega * t), v / omega * (1 - math.cos(omega * t)), omega * t)
    np.testing.assert_allclose((x, y, yaw), expected, atol=1e-12)


def test_observation_space(paper_env):
    space = paper_env.observation_space
    assert isinstance(space, gym.spaces.Dict)
    assert set(space.spaces) == {"image", "scan", "goal"}
    assert space["image"].shape == (4, 80, 80) and space["image"].dtype == np.uint8
    assert space["scan"].shape == (180,) and space["scan"].dtype == np.float32
    assert space["goal"].shape == (2,) and space["goal"].dtype == np.float32
    assert space["scan"].low.min() == np.float32(0.1) and space["scan"].high.max() == np.float32(10.0)
    np.testing.assert_allclose(space["goal"].low, [0.0, -math.pi], rtol=1e-6)
    np.testing.assert_allclose(space["goal"].high, [30 * math.sqrt(2), math.pi], rtol=1e-6)
    obs, _ = paper_env.reset(seed=0)
    assert space.contains(obs)
    for key in ("image", "scan", "goal"):
        assert obs[key].dtype == space[key].dtype and obs[key].shape == space[key].shape


def test_observations_stay_in_space(small_env):
    small_env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs, reward, terminated, truncated, info = small_env.step(int(rng.integers(11)))
        assert small_env.observation_space.contains(obs)
        assert isinstance(reward, float)
        if terminated or truncated:
            obs, _ = small_env.reset()
            assert small_env.observation_space.contains(obs)


def test_gymnasium_env_checker(small_env):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(small_env)
    # The only warning allowed is the one about render modes (the env has no spec).
    messages = [str(w.message) for w in caught if "render" not in str(w.message)]
    assert messages == []


def test_the_registered_step_limit_is_the_paper_presets():
    from qrkit.config import EpisodeConfig
    from qrkit.registration import MAX_EPISODE_STEPS

    assert gym.spec("qrkit/Nav-v0").max_episode_steps == MAX_EPISODE_STEPS == EpisodeConfig().max_steps


def test_gymnasium_make():
    env = gym.make("qrkit/Nav-v0", preset_name="small")
    try:
        assert env.unwrapped.config.world.size == 10.0
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            if terminated or truncated:
                break
        assert set(info) == INFO_KEYS
    finally:
        env.close()


def test_config_and_preset_together_is_an_error(small_env):
    with pytest.raises(ValueError, match="either config or preset_name"):
        NavEnv(config=small_env.config, preset_name="small")


def test_frame_stack(small_env):
    obs, _ = small_env.reset(seed=1)
    first = obs["image"]
    for k in range(1, 4):
        np.testing.assert_array_equal(first[k], first[0])
    np.testing.assert_array_equal(first[-1], small_env.last_record.frame)
    stacks = [first]
    for _ in range(4):
        obs, *_ = small_env.step(10)  # turn in place: each frame differs from the last
        stacks.append(obs["image"])
    for previous, current in zip(stacks, stacks[1:]):
        np.testing.assert_array_equal(current[:-1], previous[1:])  # shifted, oldest dropped
        assert not np.array_equal(current[-1], previous[-1])
    np.testing.assert_array_equal(stacks[-1][-1], small_env.last_record.frame)
    # After four steps no copy of the reset frame is left.
    assert not np.array_equal(stacks[-1][0], first[0])
    # Observations are copies: changing one does not change the next.
    stacks[-1][:] = 0
    obs, *_ = small_env.step(9)
    assert obs["image"][:-1].any()


def test_reset_clears_the_frame_stack(small_env):
    small_env.reset(seed=1)
    for _ in range(3):
        small_env.step(10)
    obs, _ = small_env.reset(seed=2)
    for k in range(1, 4):
        np.testing.assert_array_equal(obs["image"][k], obs["image"][0])


def test_info_after_reset_and_step(small_env):
    obs, info = small_env.reset(seed=4)
    assert set(info) == INFO_KEYS
    assert info["step"] == 0 and info["sim_time_ns"] == 0
    assert info["path_length"] == 0.0 and info["outcome"] is None
    assert info["twist"] == (0.0, 0.0)
    assert info["reward_terms"] == dict.fromkeys(("obstacle", "progress", "smoothness", "goal", "collision"), 0.0)
    np.testing.assert_array_equal(info["pose"], small_env.world.start)
    assert isinstance(small_env.last_record, StepRecord) and small_env.last_record.action == -1
    for k in range(1, 4):
        obs, reward, terminated, truncated, info = small_env.step(6)
        assert set(info) == INFO_KEYS
        assert info["step"] == k
        assert info["sim_time_ns"] == k * 500_000_000 and isinstance(info["sim_time_ns"], int)
        assert info["pose"].shape == (3,) and info["pose"].dtype == np.float64
        assert -math.pi <= info["pose"][2] <= math.pi
        assert reward == small_env.last_record.reward
        if terminated or truncated:
            break
    # info holds copies.
    info["pose"][:] = 99.0
    assert small_env.last_record.pose[0] != 99.0


def test_path_length_sums_speed_times_period(small_env):
    rng = np.random.default_rng(5)
    for seed in range(3):
        small_env.reset(seed=seed)
        expected = 0.0
        for _ in range(40):
            action = int(rng.integers(11))
            v = TABLE_I[action][0]
            before = small_env.last_record.path_length
            obs, reward, terminated, truncated, info = small_env.step(action)
            if terminated:  # stopped early along the arc: at most a full period's travel
                assert before <= info["path_length"] <= before + abs(v) * 0.5 + 1e-12
                break
            expected += abs(v) * 0.5
            assert info["path_length"] == pytest.approx(expected, abs=1e-12)
            if truncated:
                break


def test_yaw_is_wrapped_over_long_turns(small_env, world_factory):
    small_env.reset(seed=0, options={"world": world_factory(goal=(-4.0, -4.0))})
    for k in range(1, 30):
        *_, info = small_env.step(10)
        assert -math.pi <= info["pose"][2] <= math.pi
        assert math.cos(info["pose"][2]) == pytest.approx(math.cos(0.5 * k), abs=1e-9)


def test_stepping_after_the_end_raises(make_env, config_factory, world_factory):
    env = make_env(config=config_factory("small", episode={"max_steps": 2}))
    env.reset(seed=0, options={"world": world_factory(goal=(-3.0, 3.0))})
    env.step(9)
    *_, truncated, _ = env.step(9)
    assert truncated
    with pytest.raises(RuntimeError, match="ended"):
        env.step(9)
    # After a collision too; a reset starts a new episode.
    env.reset(seed=0, options={"world": world_factory(goal=(-3.0, 3.0), obstacles=[(1.0, 0.0)])})
    _, _, terminated, _, info = env.step(2)
    assert terminated and info["outcome"] == "collision"
    with pytest.raises(RuntimeError):
        env.step(2)
    env.reset(seed=0)
    env.step(9)


def test_step_before_reset_and_bad_actions_raise(small_env):
    with pytest.raises(RuntimeError, match="reset"):
        small_env.step(0)
    small_env.reset(seed=0)
    for bad in (-1, 11, 100):
        with pytest.raises(ValueError):
            small_env.step(bad)
    small_env.step(np.int64(3))  # numpy integers are fine


def test_reset_with_a_given_world(small_env, world_factory):
    world = world_factory(start=(1.0, -2.0, 0.5), goal=(-3.0, 3.0), obstacles=[(3.0, 3.0), (-2.0, -2.0)])
    obs, info = small_env.reset(seed=0, options={"world": world})
    assert small_env.world is world
    np.testing.assert_array_equal(info["pose"], [1.0, -2.0, 0.5])
    assert obs["goal"][0] == pytest.approx(math.hypot(4.0, 5.0), abs=1e-6)
    # The next generated world has the preset's obstacle count again.
    small_env.reset(seed=1)
    assert len(small_env.world.obstacles) == small_env.config.world.num_obstacles
    assert len(small_env._scene._cubes) == small_env.config.world.num_obstacles


def test_world_of_another_size_rebuilds_the_walls(small_env, world_factory):
    world = world_factory(size=6.0, start=(1.0, 0.0, 0.0), goal=(-2.0, 0.0))
    obs, _ = small_env.reset(seed=0, options={"world": world})
    assert obs["scan"][np.argmin(np.abs(small_env._lidar.beam_angles))] == pytest.approx(2.0, abs=1e-3)
    # Driving two metres into the east wall (x = 3) collides.
    for _ in range(6):
        *_, terminated, _, info = small_env.step(2)
        if terminated:
            break
    assert info["outcome"] == "collision"
    assert info["pose"][0] + 0.25 == pytest.approx(3.0, abs=0.051)


# -- frustum culling --------------------------------------------------------------------------


def render_unculled(scene, pose, monkeypatch):
    with monkeypatch.context() as m:
        m.setattr(Scene, "_cull", lambda self, *args: None)
        for body, rgba in zip(scene._drawn_bodies, scene._drawn_rgba):
            p.changeVisualShape(body, -1, rgbaColor=rgba, physicsClientId=scene.client)
        scene._shown = np.ones(len(scene._drawn_bodies), dtype=bool)
        return scene.render(pose)


def random_poses(world, rng, count, boxes):
    half = world.size / 2
    poses = []
    while len(poses) < count:
        x, y = rng.uniform(-half + 0.3, half - 0.3, 2)
        if distance_to_boxes(np.array([[x, y]]), boxes)[0] > 0.35:
            poses.append(np.array([x, y, rng.uniform(-math.pi, math.pi)]))
    return poses


@pytest.mark.parametrize("preset_name,seeds", [("paper", [0, 1, 2]), ("small", [0, 1])])
def test_frustum_culling_does_not_change_images(make_env, monkeypatch, preset_name, seeds):
    env = make_env(preset_name=preset_name)
    scene = env._scene
    rng = np.random.default_rng(99)
    hidden_some = 0
    for seed in seeds:
        env.reset(seed=seed)
        boxes = np.concatenate([env.world.obstacle_boxes, env.world.wall_boxes])
        poses = random_poses(env.world, rng, 60, boxes)
        # Include poses at the corners, looking along the walls and into the corner.
        h = env.world.size / 2 - 0.4
        poses += [np.array([sx * h, sy * h, yaw]) for sx in (-1, 1) for sy in (-1, 1)
                  for yaw in (0.0, math.pi / 2, math.pi, -math.pi / 2, math.atan2(sy, sx))]
        # Culled renders one after another (the culling state carries from pose to pose) ...
        culled = []
        for pose in poses:
            culled.append(scene.render(pose))
            hidden_some += int(not scene._shown.all())
        # ... against renders with everything drawn.
        for pose, image in zip(poses, culled):
            np.testing.assert_array_equal(image, render_unculled(scene, pose, monkeypatch), err_msg=str(pose))
        # And culled again right after an unculled one.
        for pose in poses[:10]:
            np.testing.assert_array_equal(scene.render(pose), render_unculled(scene, pose, monkeypatch))
    assert hidden_some > 0  # culling did hide something, so the comparison means something


def test_render_does_not_depend_on_the_previous_pose(small_env):
    small_env.reset(seed=0)
    scene = small_env._scene
    pose = small_env.world.start
    reference = scene.render(pose)
    for yaw in np.linspace(-math.pi, math.pi, 9):
        scene.render(np.array([0.0, 0.0, yaw]))
        np.testing.assert_array_equal(scene.render(pose), reference)

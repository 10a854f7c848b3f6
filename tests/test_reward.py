"""Table II reward terms, by hand and through the env on hand-built scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qrkit.config import RewardConfig
from qrkit.sim.reward import TERMS, reward_terms, total_reward

CFG = RewardConfig()


def terms(config=CFG, **overrides):
    kwargs = {
        "previous_obstacle_clearance": 5.0,
        "obstacle_clearance": 5.0,
        "previous_goal_distance": 10.0,
        "goal_distance": 10.0,
        "previous_twist": (0.0, 0.0),
        "twist": (0.0, 0.0),
        "success": False,
        "collision": False,
    }
    kwargs.update(overrides)
    return reward_terms(config, **kwargs)


def test_terms_order_and_neutral_step():
    t = terms()
    assert tuple(t) == TERMS == ("obstacle", "progress", "smoothness", "goal", "collision")
    assert all(value == 0.0 for value in t.values())
    assert total_reward(t) == 0.0


PER_STEP = RewardConfig(obstacle_mode="per_step")


def test_the_paper_reading_is_the_default():
    assert CFG.obstacle_mode == "on_entry" and not CFG.walls_are_obstacles


@pytest.mark.parametrize("clearance,expected", [(0.0, -1.0), (1.0, -1.0), (1.49, -1.0), (1.5, 0.0), (1.6, 0.0), (7.0,
                                                                                                                 0.0)])
def test_obstacle_term_on_entry_from_outside(clearance, expected):
    assert terms(previous_obstacle_clearance=1.5, obstacle_clearance=clearance)["obstacle"] == expected


@pytest.mark.parametrize("previous", [0.0, 1.0, 1.49])
def test_obstacle_term_on_entry_is_not_charged_again_inside(previous):
    assert terms(previous_obstacle_clearance=previous, obstacle_clearance=1.2)["obstacle"] == 0.0
    assert terms(previous_obstacle_clearance=previous, obstacle_clearance=2.0)["obstacle"] == 0.0  # leaving


@pytest.mark.parametrize("previous", [0.0, 1.2, 1.5, 5.0])
@pytest.mark.parametrize("clearance,expected", [(0.0, -1.0), (1.49, -1.0), (1.5, 0.0), (7.0, 0.0)])
def test_obstacle_term_per_step_is_charged_on_every_step_inside(previous, clearance, expected):
    assert terms(PER_STEP, previous_obstacle_clearance=previous, obstacle_clearance=clearance)["obstacle"] == expected


def test_progress_term_closer_and_away():
    assert terms(previous_goal_distance=5.0, goal_distance=4.5)["progress"] == pytest.approx(0.05, abs=1e-15)
    assert terms(previous_goal_distance=4.5, goal_distance=5.0)["progress"] == pytest.approx(-0.05, abs=1e-15)
    assert terms(previous_goal_distance=3.0, goal_distance=3.0)["progress"] == 0.0
    d0, d1 = 7.3, 6.85
    assert terms(previous_goal_distance=d0, goal_distance=d1)["progress"] == 0.1 * (d0 - d1)


@pytest.mark.parametrize("previous,current,expected", [
    ((0.0, 0.0), (1.0, 0.0), -0.01),
    ((1.0, 0.0), (1.0, 0.0), 0.0),
    ((1.0, -1.0), (1.0, 1.0), -0.02),
    ((1.0, 1.0), (0.5, -1.0), -0.025),
    ((0.0, 1.0), (0.5, 0.0), -0.015),
    ((0.5, 0.0), (0.0, 0.0), -0.005),
])
def test_smoothness_term(previous, current, expected):
    value = terms(previous_twist=previous, twist=current)["smoothness"]
    assert value == pytest.approx(expected, abs=1e-15)
    assert value <= 0.0


def test_goal_and_collision_terms():
    assert terms(success=True)["goal"] == 20.0
    assert terms(success=True)["collision"] == 0.0
    assert terms(collision=True)["collision"] == -20.0
    assert terms(collision=True)["goal"] == 0.0


def test_terms_follow_the_config():
    config = RewardConfig(obstacle_distance=0.5, obstacle_penalty=-2.0, progress_scale=1.0, smoothness_scale=0.5,
                          goal_reward=7.0, collision_penalty=-3.0)
    t = reward_terms(config, previous_obstacle_clearance=0.6, obstacle_clearance=0.4, previous_goal_distance=2.0,
                     goal_distance=1.5,
                     previous_twist=(0.0, 0.0), twist=(1.0, -1.0), success=True, collision=True)
    assert t == {"obstacle": -2.0, "progress": 0.5, "smoothness": -1.0, "goal": 7.0, "collision": -3.0}
    assert reward_terms(config, previous_obstacle_clearance=0.6, obstacle_clearance=0.5, previous_goal_distance=1.0,
                        goal_distance=1.0,
                        previous_twist=(0.0, 0.0), twist=(0.0, 0.0), success=False, collision=False)["obstacle"] == 0.0


def test_total_is_the_sum_in_terms_order():
    t = {"obstacle": -1.0, "progress": 0.1 * (7.3 - 6.85), "smoothness": -0.015, "goal": 0.0, "collision": -20.0}
    expected = 0.0
    for name in TERMS:
        expected += t[name]
    assert total_reward(t) == expected
    # Dict order does not matter: the fixed TERMS order does.
    assert total_reward(dict(reversed(list(t.items())))) == expected
    assert total_reward(t) == pytest.approx(sum(t.values()))


def test_total_order_is_bitwise():
    # Floating-point addition is not associative: the TERMS order is the one summed.
    t = {"obstacle": 1e16, "progress": 1.0, "smoothness": -1e16, "goal": 1.0, "collision": 0.0}
    assert total_reward(t) == ((((0.0 + 1e16) + 1.0) + -1e16) + 1.0) + 0.0


# -- through the env, on hand-built scenes ----------------------------------------------------

DRIVE, STAND = 2, 9  # (v, w) = (1, 0) and (0, 0)


def run(env, world, actions):
    obs, info = env.reset(seed=0, options={"world": world})
    steps = []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        steps.append((reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return steps


def test_drive_straight_to_the_goal(small_env, world_factory):
    steps = run(small_env, world_factory(goal=(3.0, 0.0)), [DRIVE] * 10)
    assert len(steps) == 5
    for _reward, terminated, truncated, info in steps[:4]:
        assert not terminated and not truncated and info["outcome"] is None
        assert info["reward_terms"]["goal"] == 0.0
        assert info["reward_terms"]["progress"] == pytest.approx(0.05, abs=1e-12)
        assert info["reward_terms"]["obstacle"] == 0.0
    assert steps[0][3]["reward_terms"]["smoothness"] == pytest.approx(-0.01)
    assert all(s[3]["reward_terms"]["smoothness"] == 0.0 for s in steps[1:])
    reward, terminated, truncated, info = steps[-1]
    assert terminated and not truncated
    assert info["outcome"] == "success"
    assert info["reward_terms"]["goal"] == 20.0
    assert info["reward_terms"]["collision"] == 0.0
    # The robot stops at the first sub-pose within 1 m of the goal: x = 2.05, one 0.05 m sub-step in.
    np.testing.assert_allclose(info["pose"], [2.05, 0.0, 0.0], atol=1e-12)
    assert info["path_length"] == pytest.approx(2.05, abs=1e-12)
    assert info["reward_terms"]["progress"] == pytest.approx(0.1 * (1.0 - 0.95), abs=1e-9)
    assert reward == total_reward(info["reward_terms"])


def test_drive_into_a_cube(small_env, world_factory):
    # Cube face at x = 1.5; the body's front is 0.25 m ahead of its centre.
    steps = run(small_env, world_factory(goal=(-3.0, 3.0), obstacles=[(2.0, 0.0)]), [DRIVE] * 10)
    assert len(steps) == 3
    reward, terminated, truncated, info = steps[-1]
    assert terminated and not truncated
    assert info["outcome"] == "collision"
    assert info["reward_terms"]["collision"] == small_env.config.reward.collision_penalty == -20.0
    assert info["reward_terms"]["goal"] == 0.0
    # Stopped at the first sub-pose that penetrates, within one collision step of contact.
    front = info["pose"][0] + small_env.config.robot.length / 2
    assert 1.5 < front <= 1.5 + small_env.config.robot.collision_step + 1e-9
    np.testing.assert_allclose(info["pose"], [1.3, 0.0, 0.0], atol=1e-12)
    assert info["path_length"] == pytest.approx(1.3, abs=1e-12)
    # The zone (1.5 m from the face) was entered on the first step, from a start 1.5 m away.
    assert [s[3]["reward_terms"]["obstacle"] for s in steps] == [-1.0, 0.0, 0.0]
    assert reward == total_reward(info["reward_terms"])


def test_collision_penalty_follows_config(make_env, config_factory, world_factory):
    env = make_env(config=config_factory("small", reward={"collision_penalty": -7.5}))
    steps = run(env, world_factory(goal=(-3.0, 3.0), obstacles=[(2.0, 0.0)]), [DRIVE] * 10)
    assert steps[-1][3]["outcome"] == "collision"
    assert steps[-1][3]["reward_terms"]["collision"] == -7.5


def test_collision_with_a_wall(small_env, world_factory):
    # Facing the east wall (inner face x = 5) from x = 3.5: the front passes 5 within 2 steps.
    steps = run(small_env, world_factory(start=(3.5, 0.0, 0.0), goal=(-3.0, 0.0)), [DRIVE] * 10)
    reward, terminated, truncated, info = steps[-1]
    assert info["outcome"] == "collision" and terminated
    front = info["pose"][0] + 0.25
    assert 5.0 < front <= 5.05 + 1e-9


def test_turning_in_place_next_to_a_cube_collides(small_env, world_factory):
    # Centre 0.3 m from a cube face: the 0.32 m half-diagonal sweeps into it while turning.
    steps = run(small_env, world_factory(goal=(-3.0, 3.0), obstacles=[(0.8, 0.0)]), [10])
    assert steps[-1][3]["outcome"] == "collision"
    assert steps[-1][3]["path_length"] == 0.0


PER_STEP_REWARD = {"obstacle_mode": "per_step"}


def test_standing_next_to_a_cube_costs_the_obstacle_term_per_step(make_env, config_factory, world_factory):
    # Cube [0.5, 1.5]^2: 0.71 m from the centre, not touching the body.
    world = world_factory(goal=(-3.0, 3.0), obstacles=[(1.0, 1.0)])
    per_step = make_env(config=config_factory("small", reward=PER_STEP_REWARD))
    on_entry = make_env(preset_name="small")
    for env, expected in ((per_step, -1.0), (on_entry, 0.0)):  # on entry: it started inside, never entered
        steps = run(env, world, [STAND] * 3)
        assert len(steps) == 3
        for _reward, terminated, truncated, info in steps:
            assert not terminated and not truncated
            assert info["reward_terms"]["obstacle"] == expected
            assert info["reward_terms"]["collision"] == 0.0


def test_obstacle_term_threshold_in_the_env(make_env, config_factory, world_factory):
    env = make_env(config=config_factory("small", reward=PER_STEP_REWARD))
    # Cube face 1.6 m ahead: no penalty; 1.4 m: penalty.
    far = run(env, world_factory(goal=(-3.0, 3.0), obstacles=[(2.1, 0.0)]), [STAND])
    assert far[0][3]["reward_terms"]["obstacle"] == 0.0
    near = run(env, world_factory(goal=(-3.0, 3.0), obstacles=[(1.9, 0.0)]), [STAND])
    assert near[0][3]["reward_terms"]["obstacle"] == -1.0


def test_driving_into_the_zone_is_charged_once_on_entry(small_env, world_factory):
    # Cube face at x = 3.5; 0.5 m per step: clearance 3.0, 2.5, 2.0, 1.5 (outside), 1.0 (entered), then still.
    steps = run(small_env, world_factory(goal=(-3.0, 3.0), obstacles=[(4.0, 0.0)]), [DRIVE] * 5 + [STAND] * 2)
    assert [info["reward_terms"]["obstacle"] for *_, info in steps] == [0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0]


def test_walls_count_as_obstacles_only_when_configured(make_env, config_factory, world_factory):
    world = world_factory(start=(4.0, 0.0, math.pi), goal=(-3.0, 0.0))  # 1 m from the east wall
    with_walls = make_env(config=config_factory("small", reward={**PER_STEP_REWARD, "walls_are_obstacles": True}))
    assert run(with_walls, world, [STAND])[0][3]["reward_terms"]["obstacle"] == -1.0
    without = make_env(config=config_factory("small", reward=PER_STEP_REWARD))
    assert run(without, world, [STAND])[0][3]["reward_terms"]["obstacle"] == 0.0


def test_step_limit_truncates(make_env, config_factory, world_factory):
    env = make_env(config=config_factory("small", episode={"max_steps": 3}))
    steps = run(env, world_factory(goal=(-3.0, 3.0)), [STAND] * 10)
    assert len(steps) == 3
    for _reward, terminated, truncated, info in steps[:2]:
        assert not terminated and not truncated and info["outcome"] is None
    reward, terminated, truncated, info = steps[-1]
    assert truncated and not terminated
    assert info["outcome"] == "timeout"
    assert info["step"] == 3
    assert info["reward_terms"]["goal"] == 0.0 and info["reward_terms"]["collision"] == 0.0


def test_success_on_the_last_step_is_terminated_not_truncated(make_env, config_factory, world_factory):
    env = make_env(config=config_factory("small", episode={"max_steps": 5}))
    steps = run(env, world_factory(goal=(3.0, 0.0)), [DRIVE] * 10)
    reward, terminated, truncated, info = steps[-1]
    assert info["step"] == 5 and info["outcome"] == "success"
    assert terminated and not truncated


def test_progress_terms_add_up_to_the_distance_covered(small_env, world_factory):
    world = world_factory(start=(-3.0, -2.0, 0.3), goal=(3.0, 2.5))
    obs, info = small_env.reset(seed=0, options={"world": world})
    d0 = math.hypot(*(world.goal - world.start[:2]))
    total = 0.0
    for action in [2, 3, 2, 1, 6, 2, 4, 2]:
        obs, reward, terminated, truncated, info = small_env.step(action)
        total += info["reward_terms"]["progress"]
        if terminated or truncated:
            break
    d = math.hypot(*(world.goal - info["pose"][:2]))
    assert total == pytest.approx(0.1 * (d0 - d), abs=1e-6)


def test_standing_still_earns_no_progress(small_env, world_factory):
    world = world_factory(start=(0.1, 0.2, 0.3), goal=(3.1, 0.7))
    distance = math.hypot(3.0, 0.5)
    assert float(np.float32(distance)) != distance  # a distance float32 does not hold exactly
    steps = run(small_env, world, [STAND] * 3)
    for _reward, _terminated, _truncated, info in steps:
        np.testing.assert_array_equal(info["pose"][:2], world.start[:2])
        assert info["reward_terms"]["progress"] == 0.0


def test_success_wins_a_tie_with_collision(small_env, world_factory):
    # Step 3's first sub-pose (x = 1.05) is both within 1 m of the goal and 1 cm into the cube.
    steps = run(small_env, world_factory(goal=(2.0, 0.0), obstacles=[(1.79, 0.0)]), [DRIVE] * 10)
    reward, terminated, truncated, info = steps[-1]
    assert len(steps) == 3 and info["outcome"] == "success"
    np.testing.assert_allclose(info["pose"], [1.05, 0.0, 0.0], atol=1e-12)
    assert info["reward_terms"]["goal"] == 20.0 and info["reward_terms"]["collision"] == 0.0
    # 5 cm closer, the body touches the cube one sub-pose before the goal is reached.
    steps = run(small_env, world_factory(goal=(2.0, 0.0), obstacles=[(1.74, 0.0)]), [DRIVE] * 10)
    assert steps[-1][3]["outcome"] == "collision"
    np.testing.assert_allclose(steps[-1][3]["pose"], [1.0, 0.0, 0.0], atol=1e-12)


def test_an_episode_logged_before_obstacle_mode_still_verifies(tmp_path, monkeypatch, config_factory):
    # An earlier qrkit charged the term on every step and stored configs without the field.
    import qrkit.log.writer as writer
    from qrkit.log.reader import read_episode
    from qrkit.log.verify import VERIFIED_TOPICS, verify_episode
    from qrkit.rollout.record import record_dataset

    config = config_factory("small", reward={"obstacle_mode": "per_step", "walls_are_obstacles": True})

    class Stored:
        """The config as that qrkit stored it; everything else as today's."""

        def to_dict(self):
            data = config.to_dict()
            del data["reward"]["obstacle_mode"]
            return data

        def __getattr__(self, name):
            return getattr(config, name)

    real = writer.EpisodeWriter.__init__

    def writes_as_before(self, *args, **kwargs):
        args = [Stored() if a is config else a for a in args]
        kwargs = {k: Stored() if v is config else v for k, v in kwargs.items()}
        real(self, *args, **kwargs)

    monkeypatch.setattr(writer.EpisodeWriter, "__init__", writes_as_before)
    rows = record_dataset(tmp_path / "old", config, episodes=1, seed=4, policy="scripted")
    monkeypatch.undo()
    path = tmp_path / "old" / rows[0]["file"]
    assert '"obstacle_mode"' not in path.read_bytes().decode("latin-1")
    assert verify_episode(read_episode(path, VERIFIED_TOPICS)) is None

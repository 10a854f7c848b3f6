"""The paper's path metrics on hand-built trajectories and on a real straight drive."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qrkit.eval.metrics import summarize
from qrkit.rollout.episodes import drive
from qrkit.rollout.metrics import EpisodeResult, Rounds, avoidance_path, rounds_within, shortest_path_length, spl
from qrkit.rollout.policies import BUILTIN_POLICIES


def result(path_xy, goal=(10.0, 0.0), outcome="success", goal_distance=1.0, steps=None, episode=0) -> EpisodeResult:
    """An EpisodeResult for a hand-built polyline from path_xy[0] towards `goal`."""
    path = np.asarray(path_xy, dtype=np.float64)
    straight = float(np.hypot(*(np.asarray(goal) - path[0])))
    return EpisodeResult(
        episode=episode, seed=0, outcome=outcome, steps=len(path) - 1 if steps is None else steps, episode_return=0.0,
        path_length=float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()), straight_line_distance=straight,
        shortest_path_length=shortest_path_length(straight, goal_distance),
        path=np.column_stack([path, np.zeros(len(path))]),
    )


def test_a_straight_drive_to_the_goal_edge_has_no_avoidance_path_and_spl_1():
    straight = result([(0, 0), (4.5, 0), (9, 0)])  # stops 1 m short: where the episode succeeds
    assert straight.shortest_path_length == 9.0
    assert straight.avoidance_path == 0.0
    assert straight.spl == 1.0


def test_a_known_detour_gives_its_extra_length():
    # Up 4 m, across 9 m, down 4 m: 17 m where 9 would do.
    detour = result([(0, 0), (0, 4), (9, 4), (9, 0)])
    assert detour.path_length == 17.0
    assert detour.avoidance_path == pytest.approx(8.0)
    assert detour.spl == pytest.approx(9 / 17)
    assert detour.to_dict()["avoidance_path"] == pytest.approx(8.0)


def test_failures_score_zero_spl_and_the_reference_length_never_goes_negative():
    assert spl(False, 9.0, 9.0) == 0.0
    assert shortest_path_length(0.6, 1.0) == 0.0  # started inside the goal region
    assert spl(True, 0.0, 0.0) == 1.0
    assert avoidance_path(12.5, 9.0) == 3.5


def test_summary_means_route_and_avoidance_over_successes_only():
    episodes = [result([(0, 0), (9, 0)]), result([(0, 0), (0, 4), (9, 4), (9, 0)]),
                result([(0, 0), (1, 0)], outcome="collision")]
    summary = summarize(episodes)
    assert summary.successes == 2
    assert summary.success_rate == pytest.approx(2 / 3)
    assert summary.mean_path_length == pytest.approx((9 + 17) / 2)
    assert summary.mean_avoidance_path == pytest.approx(4.0)
    assert summary.spl == pytest.approx((1 + 9 / 17 + 0) / 3)
    none = summarize([result([(0, 0), (1, 0)], outcome="timeout")])
    assert none.mean_path_length is None and none.mean_avoidance_path is None


def test_rounds_count_the_episodes_that_end_within_the_budget():
    episodes = [result([(0, 0), (9, 0)], steps=s, outcome=o, episode=k)
                for k, (s, o) in enumerate([(10, "success"), (20, "collision"), (30, "success")])]
    assert rounds_within(episodes, 30) == Rounds(step_budget=30, rounds=2, goals=1, collisions=1, timeouts=0, steps=30)
    assert rounds_within(episodes, 29).rounds == 1
    assert rounds_within(episodes, 60).goals == 2
    with pytest.raises(ValueError, match="fewer than 61"):
        rounds_within(episodes, 61)


class Forward:
    """Always the fastest straight action."""

    name = "forward"

    def __init__(self, config):
        self._action = max((v, i) for i, (v, w) in enumerate(config.robot.actions) if w == 0)[1]

    def reset(self, seed):
        pass

    def act(self, observation):
        return self._action

    def describe(self):
        return {"kind": "test"}


def test_a_simulated_straight_drive_has_an_avoidance_path_within_one_collision_step(make_env, world_factory):
    env = make_env(preset_name="small")
    world = world_factory(start=(-3.0, 0.0, 0.0), goal=(3.0, 0.0))
    observation, _ = env.reset(seed=0, options={"world": world})
    driven = drive(env, Forward(env.config), observation, seed=0)
    assert driven.outcome == "success"
    assert driven.shortest_path_length == pytest.approx(5.0)
    # The step ends at the first sub-pose inside the goal region: at most one sub-step past its edge.
    assert 0.0 <= driven.avoidance_path <= env.config.robot.collision_step + 1e-9
    assert driven.spl == pytest.approx(1.0, abs=0.02)
    assert driven.path.shape == (driven.steps + 1, 3)
    assert np.allclose(driven.path[0], world.start)
    assert math.hypot(*(driven.path[-1, :2] - world.goal)) < env.config.reward.goal_distance


def test_builtin_policies_describe_themselves():
    assert all(cls.describe(None) == {"kind": "builtin"} for cls in BUILTIN_POLICIES.values())

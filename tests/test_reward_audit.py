"""The reward audit: the grid planner, its follower, the penalised floor and the drivers' returns."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from qrkit.config import preset
from qrkit.eval.reward_audit import DRIVERS, RouteFollower, audit_reward, penalised_floor, plan_route
from qrkit.sim.geometry import distance_to_boxes
from qrkit_cli.main import cli


def test_penalised_floor_of_one_cube(world_factory):
    world = world_factory(goal=(-3.0, 3.0), obstacles=[(0.0, 0.0)])
    share = penalised_floor(preset("small"), world)
    # A 1 m cube's 1.5 m zone: a 4 m square with rounded corners, 16 - (4 - pi) 1.5^2 m^2, of 100 m^2.
    assert share["cubes"] == pytest.approx((16 - (4 - math.pi) * 1.5 ** 2) / 100, abs=0.01)
    assert share["counted"] == share["cubes"]  # walls are not obstacles in the paper's reading
    # The walls' zones: a 1.5 m band inside the 10 m square.
    assert share["walls"] == pytest.approx(1 - 7 ** 2 / 100, abs=0.01)


def test_the_direct_route_passes_close_and_the_clear_route_keeps_out_of_the_zone(world_factory):
    world = world_factory(start=(-4.0, 0.0, 0.0), goal=(4.0, 0.0), obstacles=[(0.0, 0.0)])
    boxes = np.concatenate([world.obstacle_boxes, world.wall_boxes])
    direct = plan_route(world, boxes, world.obstacle_boxes, 0.42, 1.5, zone_weight=0.0)
    clear = plan_route(world, boxes, world.obstacle_boxes, 0.42, 1.5, zone_weight=20.0)
    for route in (direct, clear):
        np.testing.assert_allclose(route[-1], world.goal)
        assert np.hypot(*(route[0] - world.start[:2])) < 0.25
        assert distance_to_boxes(route, boxes).min() >= 0.42
    assert distance_to_boxes(direct, world.obstacle_boxes).min() < 1.0
    assert distance_to_boxes(clear, world.obstacle_boxes).min() >= 1.5 - 0.25  # a cell of slack
    length = lambda route: np.hypot(*np.diff(route, axis=0).T).sum()  # noqa: E731
    assert 8.0 < length(direct) < length(clear)


def test_the_follower_drives_around_a_cube_to_the_goal(make_env, world_factory):
    env = make_env(preset_name="small")
    world = world_factory(start=(-4.0, 0.0, 0.0), goal=(4.0, 0.0), obstacles=[(0.0, 0.0)])
    env.reset(seed=0, options={"world": world})
    follower = RouteFollower(env.config, world, zone_weight=0.0)
    for _ in range(60):
        *_, terminated, truncated, info = env.step(follower.act(env.last_record.pose))
        if terminated or truncated:
            break
    assert info["outcome"] == "success"
    assert info["path_length"] < 9.0  # 7 m to the 1 m ring and a little detour


def test_audit_on_the_small_task(config_factory):
    result = audit_reward(preset("small"), episodes=3, seed=1000)
    assert [d.driver for d in result.drivers] == list(DRIVERS)
    still, scripted, direct, clear = result.drivers
    # Standing still never enters a zone, never progresses, never changes speed: exactly 0.
    assert still.discounted_return == still.undiscounted_return == 0.0 and still.success_rate == 0.0
    assert direct.success_rate == clear.success_rate == 1.0
    assert direct.steps_per_success <= clear.steps_per_success
    assert direct.negative_share == 0.0
    for d in result.drivers[1:]:
        assert d.success_discounted_return < d.success_undiscounted_return  # discounting shrinks the +20
    per_step = audit_reward(config_factory("small", reward={"obstacle_mode": "per_step"}), episodes=3, seed=1000)
    assert per_step.drivers[2].obstacle_charges_per_success > direct.obstacle_charges_per_success
    assert per_step.penalised_floor == result.penalised_floor  # the zones are the same; only the charge differs


def test_reward_audit_command(tmp_path):
    out = tmp_path / "audit.json"
    result = CliRunner().invoke(cli, ["reward-audit", "--preset", "small", "--episodes", "2", "--out", str(out)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "on_entry within 1.5 m of cubes" in result.output
    for driver in DRIVERS:
        assert driver in result.output
    data = json.loads(out.read_text())
    assert [d["driver"] for d in data["drivers"]] == list(DRIVERS)
    assert data["drivers"][0]["success_discounted_return"] is None  # no successes: null, not NaN
    assert data["config"]["reward"]["obstacle_mode"] == "on_entry"


@pytest.mark.parametrize("args,message", [
    (["--gamma", "nan"], "gamma: must be within [0, 1], got nan"),
    (["--out", "/nonexistent-folder/a.json"], "no folder"),
    (["--config", "{still}"], "(0, 0) action"),
    (["--config", "{big}"], "world.size"),
])
def test_reward_audit_refuses_in_one_line_before_driving(tmp_path, args, message):
    (tmp_path / "still.yaml").write_text("robot: {actions: [[1.0, 0.0], [0.5, 1.0]]}\n")
    (tmp_path / "big.yaml").write_text("world: {size: 400.0}\n")
    args = [a.format(still=tmp_path / "still.yaml", big=tmp_path / "big.yaml") for a in args]
    result = CliRunner().invoke(cli, ["reward-audit", "--episodes", "1", *args])
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output, result.output


def test_a_walled_off_goal_is_reported_as_the_world_s(tmp_path, world_factory):
    # The goal boxed in by four cubes: no route for the planner.
    world = world_factory(start=(-4.0, 0.0, 0.0), goal=(3.0, 0.0),
                          obstacles=[(2.0, 0.0), (4.0, 0.0), (3.0, 1.0), (3.0, -1.0), (2.0, 1.0), (4.0, 1.0),
                                     (2.0, -1.0), (4.0, -1.0)])
    boxes = np.concatenate([world.obstacle_boxes, world.wall_boxes])
    assert plan_route(world, boxes, world.obstacle_boxes, 0.42, 1.5, zone_weight=0.0) is None
    follower = RouteFollower(preset("small"), world, zone_weight=0.0)
    assert not follower.planned and len(follower.route) == 2

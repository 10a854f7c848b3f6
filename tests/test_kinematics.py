"""Unicycle arc integration against closed forms, and collision sub-step spacing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qrkit.sim.kinematics import arc_poses, substep_times


def test_straight_line():
    times = np.array([0.0, 0.5, 1.0, 2.0])
    yaw = 0.3
    poses = arc_poses(np.array([1.0, -2.0, yaw]), 0.8, 0.0, times)
    assert poses.shape == (4, 3)
    np.testing.assert_allclose(poses[:, 0], 1.0 + 0.8 * times * math.cos(yaw), rtol=0, atol=1e-15)
    np.testing.assert_allclose(poses[:, 1], -2.0 + 0.8 * times * math.sin(yaw), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(poses[:, 2], yaw)


def test_straight_along_x_is_exact():
    poses = arc_poses(np.array([0.0, 0.0, 0.0]), 1.0, 0.0, np.array([0.05, 0.5]))
    np.testing.assert_array_equal(poses, [[0.05, 0.0, 0.0], [0.5, 0.0, 0.0]])


def test_pure_rotation():
    times = np.linspace(0.1, 3.0, 7)
    poses = arc_poses(np.array([2.0, 3.0, -1.0]), 0.0, 1.0, times)
    np.testing.assert_array_equal(poses[:, 0], 2.0)
    np.testing.assert_array_equal(poses[:, 1], 3.0)
    np.testing.assert_allclose(poses[:, 2], -1.0 + times, atol=1e-15)


@pytest.mark.parametrize("v,omega", [(1.0, 1.0), (0.5, 1.0), (1.0, 0.5), (1.0, -0.5), (0.5, -1.0)])
def test_half_circle_turns_around_at_two_radii(v, omega):
    # From the origin facing +x, after t = pi/|w| the robot is 2 v/w to the side, heading reversed.
    t = math.pi / abs(omega)
    x, y, yaw = arc_poses(np.zeros(3), v, omega, np.array([t]))[0]
    assert x == pytest.approx(0.0, abs=1e-12)
    assert y == pytest.approx(2 * v / omega, abs=1e-12)  # left (+y) for w > 0, right for w < 0
    assert math.cos(yaw) == pytest.approx(-1.0, abs=1e-12)
    assert yaw == pytest.approx(math.copysign(math.pi, omega), abs=1e-12)


def test_quarter_circle_from_a_rotated_pose():
    # Heading +y from (1, 1), turning left with radius 2: a quarter turn ends at (-1, 3) heading -x.
    v, omega = 1.0, 0.5
    x, y, yaw = arc_poses(np.array([1.0, 1.0, math.pi / 2]), v, omega, np.array([math.pi / 2 / omega]))[0]
    assert (x, y) == (pytest.approx(-1.0, abs=1e-12), pytest.approx(3.0, abs=1e-12))
    assert yaw == pytest.approx(math.pi, abs=1e-12)


@pytest.mark.parametrize("start", [(0.0, 0.0, 0.0), (3.0, -1.0, 2.5), (-4.0, 2.0, -0.7)])
def test_full_circle_returns_to_start(start):
    start = np.array(start)
    v, omega = 1.0, 0.5
    times = np.linspace(0, 2 * math.pi / omega, 101)[1:]
    poses = arc_poses(start, v, omega, times)
    np.testing.assert_allclose(poses[-1, :2], start[:2], atol=1e-12)
    assert poses[-1, 2] == pytest.approx(start[2] + 2 * math.pi, abs=1e-12)  # yaw left unwrapped
    # Every pose lies on the circle of radius v/w around the turning centre.
    centre = start[:2] + (v / omega) * np.array([-math.sin(start[2]), math.cos(start[2])])
    np.testing.assert_allclose(np.hypot(*(poses[:, :2] - centre).T), v / omega, rtol=1e-12)


def test_matches_fine_euler_integration():
    pose, v, omega, period = np.array([0.5, -0.5, 1.0]), 0.7, -0.9, 0.5
    exact = arc_poses(pose, v, omega, np.array([period]))[0]
    steps = 200_000
    dt = period / steps
    x, y, yaw = pose
    for _ in range(4):  # vectorised midpoint integration in chunks
        k = np.arange(steps // 4)
        yaws = yaw + omega * dt * (k + 0.5)
        x += v * dt * np.cos(yaws).sum()
        y += v * dt * np.sin(yaws).sum()
        yaw += omega * dt * (steps // 4)
    np.testing.assert_allclose(exact, [x, y, yaw], atol=1e-9)


def test_tiny_omega_is_continuous_with_the_arc():
    times = np.array([0.5])
    straight = arc_poses(np.array([0.0, 0.0, 0.4]), 1.0, 1e-12, times)[0]
    arc = arc_poses(np.array([0.0, 0.0, 0.4]), 1.0, 1e-6, times)[0]
    np.testing.assert_allclose(straight[:2], arc[:2], atol=1e-6)


@pytest.mark.parametrize("v,omega", [(1.0, -1.0), (1.0, 0.0), (0.5, 1.0), (0.0, 1.0), (0.0, 0.0), (-0.3, 0.2)])
@pytest.mark.parametrize("spacing", [0.05, 0.013, 1.0])
def test_substep_times_spacing_bound(v, omega, spacing):
    period, reach = 0.5, 0.32
    times = substep_times(v, omega, period, spacing, reach)
    assert times.ndim == 1 and len(times) >= 1
    assert times[-1] == period
    assert times[0] > 0
    gaps = np.diff(np.concatenate([[0.0], times]))
    assert np.all(gaps > 0)
    np.testing.assert_allclose(gaps, gaps[0], rtol=1e-12)  # evenly spaced
    # Every body point within `reach` of the centre moves at most `spacing` between checks.
    assert np.all(gaps * (abs(v) + abs(omega) * reach) <= spacing * (1 + 1e-12))
    # And no more checks than that needs.
    travel = period * (abs(v) + abs(omega) * reach)
    assert len(times) == max(1, math.ceil(travel / spacing))


def test_substep_spacing_holds_for_body_corners():
    # Corners of a 0.5 x 0.4 body along a sharp arc move at most `spacing` between sub-poses.
    reach = 0.5 * math.hypot(0.5, 0.4)
    spacing = 0.05
    for v, omega in [(1.0, 1.0), (0.0, -1.0), (0.5, 1.0)]:
        times = substep_times(v, omega, 0.5, spacing, reach)
        poses = arc_poses(np.array([0.0, 0.0, 0.2]), v, omega, np.concatenate([[0.0], times]))
        corners = np.array([[0.25, 0.2], [0.25, -0.2], [-0.25, 0.2], [-0.25, -0.2]])
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        world_x = poses[:, 0:1] + c[:, None] * corners[:, 0] - s[:, None] * corners[:, 1]
        world_y = poses[:, 1:2] + s[:, None] * corners[:, 0] + c[:, None] * corners[:, 1]
        moves = np.hypot(np.diff(world_x, axis=0), np.diff(world_y, axis=0))
        assert moves.max() <= spacing + 1e-12

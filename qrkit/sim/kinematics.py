"""Kinematic unicycle: exact arc integration of a constant (v, ω) command.

Holding (v, ω) for t seconds moves the robot along a circular arc of radius v/ω (a straight line
when ω = 0); integrating the closed form, not Euler steps, keeps poses exact for any period.
"""

from __future__ import annotations

import math

import numpy as np

from qrkit.sim.geometry import cos_sin

# Below this |ω| (rad/s) the arc formula loses precision to cancellation; the straight-line limit
# differs from the true arc by O(ω t^2 v), under 1e-9 m for any command here.
_STRAIGHT_OMEGA = 1e-9


def arc_poses(pose: np.ndarray, v: float, omega: float, times: np.ndarray) -> np.ndarray:
    """Poses (x, y, yaw) after holding (v, ω) from `pose` for each of `times` seconds → (T, 3).

    Yaw is left unwrapped (yaw0 + ω t) so sub-poses stay continuous; wrap where it is reported.
    """
    x0, y0, yaw0 = (float(c) for c in pose)
    yaw = yaw0 + omega * times
    if abs(omega) < _STRAIGHT_OMEGA:
        x = x0 + v * times * math.cos(yaw0)
        y = y0 + v * times * math.sin(yaw0)
    else:
        radius = v / omega
        cos, sin = cos_sin(yaw)  # libm's, the same on every CPU (qrkit.sim.geometry)
        x = x0 + radius * (sin - math.sin(yaw0))
        y = y0 - radius * (cos - math.cos(yaw0))
    return np.stack([x, y, yaw], axis=1)


def substep_times(v: float, omega: float, period: float, spacing: float, reach: float) -> np.ndarray:
    """Times in (0, period] at which to check a moving body for collisions → (K,).

    Consecutive checks are at most `spacing` metres apart for every point of the body, whose
    farthest point lies `reach` metres from the centre: the centre moves |v| t and a point at
    `reach` swings |ω| t reach.
    """
    travel = period * (abs(v) + abs(omega) * reach)
    count = max(1, math.ceil(travel / spacing))
    return period * np.arange(1, count + 1) / count

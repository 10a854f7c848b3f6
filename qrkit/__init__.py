"""qrkit: reproducible distributional-RL robot navigation (QR-D3QN) on PyBullet."""

__version__ = "0.1.0"

from qrkit.sim.registration import register_envs as _register_envs

_register_envs()

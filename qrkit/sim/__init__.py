"""The simulated world: generation, PyBullet scene, kinematics, sensors, reward and the env."""

from qrkit.sim.env import NavEnv
from qrkit.sim.records import OUTCOMES, StepRecord
from qrkit.sim.world import World, generate_world

__all__ = ["NavEnv", "OUTCOMES", "StepRecord", "World", "generate_world"]

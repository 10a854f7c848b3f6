"""The simulated world: generation, PyBullet scene, kinematics, sensors, reward and the env.

`NavEnv` (and with it pybullet) loads on first use, so that reading logs or worlds needs no physics.
"""

from typing import TYPE_CHECKING, Any

from qrkit.sim.records import OUTCOMES, StepRecord
from qrkit.sim.world import World, generate_world

if TYPE_CHECKING:  # for type checkers only: at run time `__getattr__` imports it when first used
    from qrkit.sim.env import NavEnv

__all__ = ["NavEnv", "OUTCOMES", "StepRecord", "World", "generate_world"]


def __getattr__(name: str) -> Any:
    if name == "NavEnv":
        from qrkit.sim.env import NavEnv

        return NavEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

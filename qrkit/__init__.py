"""qrkit: reproducible distributional-RL robot navigation (QR-D3QN) on PyBullet."""

__version__ = "0.1.0"

from typing import TYPE_CHECKING, Any

from qrkit.registration import register_envs as _register_envs

if TYPE_CHECKING:  # for type checkers only: at run time `__getattr__` imports it when first used
    from qrkit.log.dataset import Dataset as Dataset

_register_envs()


def __getattr__(name: str) -> Any:
    # qrkit.Dataset without making `import qrkit` load the MCAP reader.
    if name == "Dataset":
        from qrkit.log.dataset import Dataset

        return Dataset
    raise AttributeError(f"module 'qrkit' has no attribute {name!r}")

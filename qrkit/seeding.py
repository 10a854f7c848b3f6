"""Seeds derived from a base seed, so episode k means the same world in every run and worker."""

from __future__ import annotations

import numpy as np


def episode_seed(base_seed: int, index: int) -> int:
    """The seed of episode `index` under `base_seed`: independent streams via SeedSequence."""
    if base_seed < 0 or index < 0:
        raise ValueError("seeds and episode indices are non-negative")
    return int(np.random.SeedSequence([base_seed, index]).generate_state(1, dtype=np.uint32)[0])


# Training episodes draw from their own stream, so the worlds an agent trains on are not the
# worlds `qrkit eval` tests it on under any base seed.
_TRAIN_STREAM = 0x747261696E  # "train"


def train_episode_seed(base_seed: int, index: int) -> int:
    """The seed of training episode `index` under `base_seed`."""
    if base_seed < 0 or index < 0:
        raise ValueError("seeds and episode indices are non-negative")
    return int(np.random.SeedSequence([base_seed, index, _TRAIN_STREAM]).generate_state(1, dtype=np.uint32)[0])

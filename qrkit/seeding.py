"""Seeds derived from a base seed, so episode k means the same world in every run and worker."""

from __future__ import annotations

import numpy as np

MAX_SEED = 2**63 - 1
"""The largest base seed: torch.manual_seed takes a 64-bit integer (SeedSequence would take any)."""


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


def pack_generator(rng: np.random.Generator) -> np.ndarray:
    """A PCG64 generator's state as int64 (10,), for checkpoints: 128-bit ints do not fit a tensor,
    their 32-bit words do."""
    state = rng.bit_generator.state
    if state["bit_generator"] != "PCG64":
        raise ValueError(f"expected a PCG64 generator, got {state['bit_generator']}")
    words = [(value >> (32 * i)) & 0xFFFFFFFF for value in (state["state"]["state"], state["state"]["inc"])
             for i in range(4)]
    return np.array([*words, state["has_uint32"], state["uinteger"]], dtype=np.int64)


def unpack_generator(packed: np.ndarray) -> dict:
    """The `bit_generator.state` dict that `pack_generator` packed."""
    words = [int(word) for word in packed.reshape(-1)]
    if len(words) != 10:
        raise ValueError(f"rng_state must have 10 entries, got {len(words)}")
    state, inc = (sum(word << (32 * i) for i, word in enumerate(words[start:start + 4])) for start in (0, 4))
    return {"bit_generator": "PCG64", "state": {"state": state, "inc": inc},
            "has_uint32": words[8], "uinteger": words[9]}

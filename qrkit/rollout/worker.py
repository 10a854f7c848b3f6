"""One rollout process's state, an env and the policies it drives, kept from episode to episode.

`qrkit.parallel.pool_map` runs `start` in each worker process (or here, with one worker) and `stop`
at the end; `drive_episode` then runs any (policy, episode) item. `qrkit record` and `qrkit eval`
share it, so both drive and log an episode the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from qrkit.config import SimConfig
from qrkit.log.recorder import EpisodeFile
from qrkit.rollout.episodes import drive, start_episode
from qrkit.rollout.metrics import EpisodeResult
from qrkit.rollout.policies import BUILTIN_POLICIES, Policy, as_policy
from qrkit.seeding import episode_seed
from qrkit.sim import NavEnv


@dataclass(frozen=True)
class Recording:
    """Where a policy's episodes are written: its dataset folder, the provenance stamp, and whether the
    files carry /qrkit/quantiles."""

    root: str
    stamp: dict[str, str]
    quantiles: bool


_state: dict[str, Any] = {}


def start(config: SimConfig, specs: tuple[str | Policy, ...], epsilon: float = 0.0) -> None:
    """Make the env of `config`; the policies `specs` (trained agents ε-greedy with `epsilon`) are made when
    first driven."""
    if not all(isinstance(spec, str) and spec in BUILTIN_POLICIES for spec in specs):
        import torch

        # One thread everywhere: the same arithmetic, hence the same greedy actions, in any number
        # of processes (batch-1 inference gains nothing from more).
        _state["threads"] = torch.get_num_threads()
        torch.set_num_threads(1)
    _state.update(config=config, specs=specs, epsilon=epsilon, env=NavEnv(config), policies={})


def stop() -> None:
    _state.pop("env").close()
    if "threads" in _state:
        import torch

        torch.set_num_threads(_state["threads"])
    _state.clear()


def drive_episode(policy: int, episode: int, seed: int, recording: Recording | None) -> tuple[EpisodeResult,
                                                                                              dict | None]:
    """Episode `episode` of `specs[policy]` on the world of `episode_seed(seed, episode)`; with
    `recording`, also written to its dataset folder, and the row for its index returned."""
    config, env, policies = _state["config"], _state["env"], _state["policies"]
    if policy not in policies:
        policies[policy] = as_policy(_state["specs"][policy], config, _state["epsilon"])
    seed_k = episode_seed(seed, episode)
    observation = start_episode(env, policies[policy], seed_k)
    log = None
    if recording is not None:
        log = EpisodeFile(recording.root, episode, seed_k, config, env.world, recording.stamp,
                          quantiles=recording.quantiles)
    result = drive(env, policies[policy], observation, seed_k, episode, log)
    return result, (log.close() if log is not None else None)

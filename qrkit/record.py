"""Record episodes of a policy into a dataset folder, in parallel and resumably.

Episode k always uses seed `episode_seed(seed, k)` and writes `data/episode_{k:06d}.mcap`, so the
files do not depend on the number of workers, and a resumed recording writes exactly what an
uninterrupted one would have.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

from qrkit.config import SimConfig
from qrkit.log.recorder import DatasetAppender, EpisodeFile
from qrkit.policies import make_policy
from qrkit.provenance import provenance
from qrkit.seeding import episode_seed
from qrkit.sim import NavEnv


def record_dataset(
    root: str | Path,
    config: SimConfig,
    *,
    episodes: int,
    seed: int,
    policy: str,
    workers: int = 1,
    resume: bool = False,
    overwrite: bool = False,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Record until the dataset holds `episodes` episodes; returns all rows, old and new."""
    probe = make_policy(policy, config)  # fails early on a bad name or checkpoint
    recording = {"seed": seed, "policy": policy}
    if hasattr(probe, "sha256"):
        recording["policy_sha256"] = probe.sha256
    stamp = provenance()
    index = DatasetAppender(root, config, recording, stamp, resume=resume, overwrite=overwrite)
    job = (config, policy, seed, str(index.root), stamp)
    for row in _run(job, range(len(index.rows), episodes), workers):
        index.append(row)
        if on_episode is not None:
            on_episode(row)
    return index.rows


def _run(job, indices: range, workers: int):
    if workers <= 1 or len(indices) <= 1:
        _init_worker(job, parent_watch=False)
        try:
            yield from map(_record_one, indices)
        finally:
            _worker.pop("env").close()
            _worker.clear()
        return
    # spawn, not fork: a forked PyBullet or torch state is not safe to reuse.
    context = multiprocessing.get_context("spawn")
    with context.Pool(min(workers, len(indices)), initializer=_init_worker, initargs=(job,)) as pool:
        yield from pool.imap(_record_one, indices)


_worker: dict[str, Any] = {}


def _init_worker(job, parent_watch: bool = True) -> None:
    config, policy = job[0], job[1]
    if parent_watch:
        _die_with_parent()
    _worker.update(job=job, env=NavEnv(config), policy=make_policy(policy, config))


def _die_with_parent() -> None:
    """A worker outliving a killed recorder would keep renaming files into the dataset."""
    try:
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG, Linux only
    except (OSError, AttributeError):
        pass


def _record_one(index: int) -> dict[str, Any]:
    config, _, seed, root, stamp = _worker["job"]
    env, policy = _worker["env"], _worker["policy"]
    seed_k = episode_seed(seed, index)
    observation, _ = env.reset(seed=seed_k)
    policy.reset(seed_k)
    episode = EpisodeFile(root, index, seed_k, config, env.world, stamp)
    episode.write(env.last_record)
    while not (env.last_record.terminated or env.last_record.truncated):
        observation, *_ = env.step(policy.act(observation))
        episode.write(env.last_record)
    return episode.close()

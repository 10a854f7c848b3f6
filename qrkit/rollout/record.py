"""Record episodes of a policy into a dataset folder, in parallel and resumably.

Episode k always uses seed `episode_seed(seed, k)` and writes `data/episode_{k:06d}.mcap`, so the
files do not depend on the number of workers, and a resumed recording writes exactly what an
uninterrupted one would have.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

from qrkit.config import SimConfig
from qrkit.log.dataset import MAX_EPISODES, DatasetError
from qrkit.parallel import pool_map
from qrkit.provenance import provenance
from qrkit.rollout import worker
from qrkit.rollout.episodes import open_recording
from qrkit.rollout.policies import make_policy
from qrkit.seeding import episode_seed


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
    on_note: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Record until the dataset holds episodes 0..`episodes`-1; returns all rows, old and new, by episode.

    `on_note` hears what resuming did to data/ (an unlisted finished episode listed, a stranger's
    file moved aside)."""
    if not 1 <= episodes <= MAX_EPISODES:
        raise DatasetError(f"--episodes {episodes}: a dataset holds from 1 to {MAX_EPISODES} episodes (its index "
                           "must stay readable)")
    probe = make_policy(policy, config)  # fails early on a bad name or checkpoint
    stamp = provenance()
    index = open_recording(root, config, probe, {"seed": seed, "policy": policy}, stamp, resume=resume,
                           overwrite=overwrite, episode_seed=functools.partial(episode_seed, seed))
    try:
        for note in index.notes:
            if on_note is not None:
                on_note(note)
        recording = worker.Recording(str(index.root), stamp, probe.distributional)
        # Each episode is listed as soon as it is finished, so a kill loses only those in flight.
        for row in pool_map(functools.partial(_record_one, seed, recording), index.missing(episodes),
                            workers=workers, initializer=worker.start, initargs=(config, (policy,)),
                            cleanup=worker.stop, in_order=False):
            index.append(row)
            if on_episode is not None:
                on_episode(row)
    finally:
        index.close()
    return index.rows


def _record_one(seed: int, recording: worker.Recording, index: int) -> dict[str, Any]:
    row = worker.drive_episode(0, index, seed, recording)[1]
    assert row is not None  # an episode driven with a recording has its row
    return row

"""Record episodes of a policy into a dataset folder, in parallel and resumably.

Episode k always uses seed `episode_seed(seed, k)` and writes `data/episode_{k:06d}.mcap`, so the
files do not depend on the number of workers, and a resumed recording writes exactly what an
uninterrupted one would have.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import math
import multiprocessing
import os
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

from qrkit.config import SimConfig
from qrkit.errors import QrkitError
from qrkit.log import dataset as ds
from qrkit.log.messages import TOPIC_TYPES
from qrkit.log.writer import FORMAT_VERSION, EpisodeWriter
from qrkit.policies import BUILTIN_POLICIES
from qrkit.provenance import provenance
from qrkit.seeding import episode_seed
from qrkit.sim import OUTCOMES, NavEnv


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
    if policy not in BUILTIN_POLICIES:
        raise QrkitError(f"unknown policy {policy!r} (choose from: {', '.join(BUILTIN_POLICIES)})")
    root = Path(root)
    ds.prepare(root, resume=resume, overwrite=overwrite)
    recording = {"seed": seed, "policy": policy}
    rows: list[dict[str, Any]] = []
    if (root / ds.INFO).exists():
        _check_resumable(root, config, recording)
        rows = ds.read_rows(root)
        if [row["episode"] for row in rows] != list(range(len(rows))):
            raise ds.DatasetError(f"{root / ds.EPISODES}: episodes are not numbered 0, 1, 2, …")
        rewrite = "".join(json.dumps(row, sort_keys=True) + "\n" for row in rows)
        ds.write_atomically(root / ds.EPISODES, rewrite.encode())  # drops a torn last line
    ds.remove_strays(root, rows)
    stamp = provenance()
    ds.write_atomically(root / ds.INFO, _info(config, recording, stamp, rows))
    todo = range(len(rows), episodes)
    job = (config, policy, seed, str(root), stamp)
    for row in _run(job, todo, workers):
        ds.append_row(root, row)
        rows.append(row)
        ds.write_atomically(root / ds.INFO, _info(config, recording, stamp, rows))
        if on_episode is not None:
            on_episode(row)
    return rows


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
    _worker.update(job=job, env=NavEnv(config), policy=BUILTIN_POLICIES[policy](config))


def _die_with_parent() -> None:
    """A worker outliving a killed recorder would keep renaming files into the dataset."""
    try:
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG, Linux only
    except (OSError, AttributeError):
        pass


def _record_one(index: int) -> dict[str, Any]:
    config, _, seed, root, stamp = _worker["job"]
    env, policy = _worker["env"], _worker["policy"]
    episode_seed_ = episode_seed(seed, index)
    relative = ds.episode_file(index)
    final = Path(root) / relative
    temp = final.with_name(final.name + ds.TEMP_SUFFIX)
    observation, _ = env.reset(seed=episode_seed_)
    policy.reset(episode_seed_)
    episode_return = 0.0
    with temp.open("wb") as stream:
        with EpisodeWriter(stream, config, index, episode_seed_, env.world, stamp) as writer:
            writer.write(env.last_record)
            record = env.last_record
            while not (record.terminated or record.truncated):
                observation, reward, _, _, _ = env.step(policy.act(observation))
                record = env.last_record
                episode_return += reward
                writer.write(record)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(temp, final)
    ds.fsync_directory(final.parent)
    data = final.read_bytes()
    return {
        "episode": index,
        "file": str(relative),
        "seed": episode_seed_,
        "steps": record.step,
        "return": episode_return,
        "outcome": record.outcome,
        "path_length": record.path_length,
        "start_goal_distance": env.world.start_goal_distance,
        "bytes": len(data),
        "sha256": hashlib.sha256(data).hexdigest(),
    }


def _check_resumable(root: Path, config: SimConfig, recording: dict[str, Any]) -> None:
    info = ds.read_info(root)
    if info.get("config") != config.to_dict():
        raise ds.DatasetError(f"{root}: recorded with a different config; resume with the same preset or file")
    for key, value in recording.items():
        if info.get("recording", {}).get(key) != value:
            raise ds.DatasetError(
                f"{root}: recorded with {key} {info.get('recording', {}).get(key)!r}, not {value!r}; "
                "resume with the same options"
            )


def _info(config: SimConfig, recording: dict[str, Any], stamp: dict[str, str], rows: list[dict]) -> bytes:
    outcomes = {name: sum(row["outcome"] == name for row in rows) for name in OUTCOMES}
    info = {
        "format": ds.DATASET_FORMAT,
        "format_version": ds.DATASET_FORMAT_VERSION,
        "episode_format_version": FORMAT_VERSION,
        "qrkit_version": stamp["qrkit_version"],
        "provenance": stamp,
        "recording": recording,
        "config": config.to_dict(),
        "actions": [
            {"id": k, "paper_action": k + 1, "linear": v, "angular": w} for k, (v, w) in enumerate(config.robot.actions)
        ],
        "sensors": {
            "camera": {"topic": "/camera/image", "encoding": "mono8", "width": config.camera.width,
                       "height": config.camera.height, "frame_stack": config.camera.frame_stack,
                       "fov_deg": config.camera.fov_deg},
            "lidar": {"topic": "/scan", "beams": config.lidar.beams,
                      "angle_min": math.radians(config.lidar.angle_min_deg),
                      "angle_max": math.radians(config.lidar.angle_max_deg),
                      "range_min": config.lidar.range_min, "range_max": config.lidar.range_max},
        },
        "topics": TOPIC_TYPES,
        "totals": {
            "episodes": len(rows),
            "steps": sum(row["steps"] for row in rows),
            "outcomes": outcomes,
            "success_rate": outcomes["success"] / len(rows) if rows else None,
            "bytes": sum(row["bytes"] for row in rows),
        },
    }
    return (json.dumps(info, indent=2, sort_keys=True) + "\n").encode()

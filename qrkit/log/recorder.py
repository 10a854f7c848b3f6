"""Appending episodes to a dataset folder as they happen, crash-safely: used by record and train."""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from qrkit.config import SimConfig
from qrkit.files import TEMP_SUFFIX, fsync_directory, write_atomically
from qrkit.log import dataset as ds
from qrkit.log.messages import topic_types
from qrkit.log.writer import FORMAT_VERSION, EpisodeWriter
from qrkit.sim import OUTCOMES
from qrkit.sim.records import StepRecord
from qrkit.sim.world import World


class EpisodeFile:
    """One episode's MCAP under a temporary name, renamed into place by `close` once complete.

    With `quantiles`, the file has the /qrkit/quantiles topic (see `EpisodeWriter.write_quantiles`).
    """

    def __init__(self, root: str | Path, index: int, seed: int, config: SimConfig, world: World,
                 stamp: dict[str, str], quantiles: bool = False):
        self.index, self.seed, self.world, self.quantiles = index, seed, world, quantiles
        self._relative = ds.episode_file(index)
        self._final = Path(root) / self._relative
        self._temp = self._final.with_name(self._final.name + TEMP_SUFFIX)
        self._stream = self._temp.open("wb")
        self._writer = EpisodeWriter(self._stream, config, index, seed, world, stamp, quantiles)
        self._return = 0.0
        self._last: StepRecord | None = None

    def write(self, record: StepRecord) -> None:
        self._writer.write(record)
        self._return += record.reward
        self._last = record

    def write_quantiles(self, step: int, time_ns: int, values: np.ndarray, chosen: int) -> None:
        self._writer.write_quantiles(step, time_ns, values, chosen)

    def discard(self) -> None:
        """Drop an episode that will not be finished (a training budget ran out in the middle of it)."""
        self._stream.close()
        self._temp.unlink()

    def close(self) -> dict[str, Any]:
        """Finish, fsync and rename the file; returns its row for episodes.jsonl."""
        self._writer.close()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        os.replace(self._temp, self._final)
        fsync_directory(self._final.parent)
        data = self._final.read_bytes()
        record = self._last
        return {
            "episode": self.index,
            "file": str(self._relative),
            "seed": self.seed,
            "steps": record.step,
            "return": self._return,
            "outcome": record.outcome,
            "path_length": record.path_length,
            "start_goal_distance": self.world.start_goal_distance,
            "bytes": len(data),
            "sha256": hashlib.sha256(data).hexdigest(),
        }


class DatasetAppender:
    """The dataset folder's index: rows of complete episodes, and info.json kept in step with them.

    Opening with `resume` keeps the first `keep_rows` complete episodes (all by default) and removes
    everything else, so a resumed producer rewrites exactly what comes next. `quantiles` says whether
    the episodes have the /qrkit/quantiles topic, for info.json's topic list.
    """

    def __init__(self, root: str | Path, config: SimConfig, recording: dict[str, Any], stamp: dict[str, str], *,
                 resume: bool, overwrite: bool, keep_rows: int | None = None, quantiles: bool = False):
        self.root, self._config, self._recording, self._stamp = Path(root), config, recording, stamp
        self._topics = topic_types(quantiles)
        ds.prepare(self.root, resume=resume, overwrite=overwrite)
        self.rows: list[dict[str, Any]] = []
        if (self.root / ds.INFO).exists():
            _check_resumable(self.root, config, recording, self._topics)
            self.rows = ds.read_rows(self.root)[:keep_rows]
            if [row["episode"] for row in self.rows] != list(range(len(self.rows))):
                raise ds.DatasetError(f"{self.root / ds.EPISODES}: episodes are not numbered 0, 1, 2, …")
            rewrite = "".join(json.dumps(row, sort_keys=True) + "\n" for row in self.rows)
            write_atomically(self.root / ds.EPISODES, rewrite.encode())  # drops a torn last line
        ds.remove_strays(self.root, self.rows)
        self._write_info()

    def append(self, row: dict[str, Any]) -> None:
        ds.append_row(self.root, row)
        self.rows.append(row)
        self._write_info()

    def _write_info(self) -> None:
        info = _info(self._config, self._recording, self._stamp, self._topics, self.rows)
        write_atomically(self.root / ds.INFO, info)


def _check_resumable(root: Path, config: SimConfig, recording: dict[str, Any], topics: dict[str, str]) -> None:
    info = ds.read_info(root)
    if info.get("config") != config.to_dict():
        raise ds.DatasetError(f"{root}: recorded with a different config; resume with the same preset or file")
    if info.get("topics") != topics:
        raise ds.DatasetError(f"{root}: recorded with the topics {sorted(info.get('topics') or {})}, "
                              f"not {sorted(topics)}; resume with the same options")
    for key, value in recording.items():
        if info.get("recording", {}).get(key) != value:
            raise ds.DatasetError(
                f"{root}: recorded with {key} {info.get('recording', {}).get(key)!r}, not {value!r}; "
                "resume with the same options"
            )


def _info(config: SimConfig, recording: dict[str, Any], stamp: dict[str, str], topics: dict[str, str],
          rows: list[dict]) -> bytes:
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
        "topics": topics,
        "totals": {
            "episodes": len(rows),
            "steps": sum(row["steps"] for row in rows),
            "outcomes": outcomes,
            "success_rate": outcomes["success"] / len(rows) if rows else None,
            "bytes": sum(row["bytes"] for row in rows),
        },
    }
    return (json.dumps(info, indent=2, sort_keys=True) + "\n").encode()

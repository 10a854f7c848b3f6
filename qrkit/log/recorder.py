"""Appending episodes to a dataset folder as they happen, crash-safely: used by record and train."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from qrkit.config import SimConfig
from qrkit.errors import QrkitError
from qrkit.files import TEMP_SUFFIX, exclusive, fsync_directory, read_regular, write_atomically
from qrkit.log import dataset as ds
from qrkit.log import messages as msg
from qrkit.log.messages import FORMAT_VERSION, topic_types
from qrkit.log.reader import MAX_EPISODE_BYTES, EpisodeLog, LogError, parse_episode
from qrkit.log.writer import EpisodeWriter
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
        assert record is not None and record.outcome is not None  # close() ends a finished episode
        return episode_row(self.index, self.seed, record.step, self._return, record.outcome, record.path_length,
                           self.world.start_goal_distance, data)


def episode_row(index: int, seed: int, steps: int, episode_return: float, outcome: str, path_length: float,
                start_goal_distance: float, data: bytes) -> dict[str, Any]:
    """The episodes.jsonl row of the episode file `data`."""
    return {
        "episode": index,
        "file": str(ds.episode_file(index)),
        "seed": seed,
        "steps": steps,
        "return": episode_return,
        "outcome": outcome,
        "path_length": path_length,
        "start_goal_distance": start_goal_distance,
        "bytes": len(data),
        "sha256": hashlib.sha256(data).hexdigest(),
    }


def _row_of(data: bytes, log: EpisodeLog) -> dict[str, Any]:
    """The row `EpisodeFile.close` gave for the file `data` (read as `log`): its return summed in the
    same order, step by step."""
    # read with every topic: /qrkit/step's columns are there
    assert log.rewards is not None and log.steps is not None and log.outcomes is not None
    assert log.path_lengths is not None
    episode_return = 0.0
    for reward in log.rewards.tolist():
        episode_return += reward
    return episode_row(log.episode, log.episode_seed, int(log.steps[-1]), episode_return, log.outcomes[-1],
                       float(log.path_lengths[-1]), log.world.start_goal_distance, data)


class DatasetAppender:
    """The dataset folder's index: rows of complete episodes, and info.json kept in step with them.

    It holds the folder's lock until `close`. Rows are appended as episodes finish, in any order
    (with several workers a later episode can finish first), so that a kill loses only the episodes
    in flight; `close` sorts them by episode. Opening with `resume` keeps the complete episodes (the
    first `keep_rows` ones when given: a resumed training rewinds to its checkpoint) and tidies
    data/: qrkit's own temporaries are removed, a finished episode that was never listed is checked
    and listed (when `episode_seed` says which seed it must have) or else moved aside, and files
    that are not episodes are left alone. `missing` lists the episodes to record next.
    `quantiles` says whether the episodes have the /qrkit/quantiles topic, for info.json's topic list.
    """

    def __init__(self, root: str | Path, config: SimConfig, recording: dict[str, Any], stamp: dict[str, str], *,
                 resume: bool, overwrite: bool, keep_rows: int | None = None, quantiles: bool = False,
                 episode_seed: Callable[[int], int] | None = None):
        self.root, self._config, self._recording, self._stamp = Path(root), config, recording, stamp
        self._topics = topic_types(quantiles)
        self.notes: list[str] = []
        self._lock = contextlib.ExitStack()
        ds.make_folder(self.root)
        self._lock.enter_context(exclusive(self.root, "a qrkit recording"))
        try:
            ds.prepare(self.root, resume=resume, overwrite=overwrite)
            self.rows: list[dict[str, Any]] = []
            if (self.root / ds.INFO).exists():
                _check_resumable(self.root, config, recording, self._topics)
                self.rows = ds.open_dataset(self.root).rows
                if keep_rows is not None:
                    dropped, self.rows = self.rows[keep_rows:], self.rows[:keep_rows]
                    if [row["episode"] for row in self.rows] != list(range(len(self.rows))):
                        raise ds.DatasetError(f"{self.root / ds.EPISODES}: episodes 0..{keep_rows - 1} are not all "
                                              "there; this run cannot resume its recording")
                    for row in dropped:  # listed, so qrkit's: recorded after the checkpoint, recorded again
                        (self.root / row["file"]).unlink(missing_ok=True)
            self._tidy(episode_seed if keep_rows is None else None)
            self._write_index()
            self._write_info()
        except BaseException:
            self._lock.close()
            raise

    def missing(self, episodes: int) -> list[int]:
        """The episodes below `episodes` that no row lists, in order."""
        listed = {row["episode"] for row in self.rows}
        return [k for k in range(episodes) if k not in listed]

    def append(self, row: dict[str, Any]) -> None:
        ds.append_row(self.root, row)
        self.rows.append(row)
        self._write_info()

    def close(self) -> None:
        """Sort the rows by episode (an uninterrupted recording gives the same bytes whatever the number
        of workers) and release the folder."""
        try:
            if [row["episode"] for row in self.rows] != sorted(row["episode"] for row in self.rows):
                self.rows.sort(key=lambda row: row["episode"])
                self._write_index()
        finally:
            self._lock.close()

    def _tidy(self, episode_seed: Callable[[int], int] | None) -> None:
        listed = {row["episode"] for row in self.rows}
        data = self.root / ds.DATA
        for path in sorted(data.iterdir()):
            number = ds.episode_number(path.name.removesuffix(TEMP_SUFFIX))
            if number is None or number in listed or path.is_symlink() or not path.is_file():
                continue  # not qrkit's, or listed
            if path.name.endswith(TEMP_SUFFIX):
                path.unlink()  # an episode that was in flight: qrkit's own temporary
                continue
            row = self._finished_row(path, number, episode_seed)
            if row is not None:
                self.rows.append(row)
                self.notes.append(f"{path}: finished but not listed (the recording stopped before listing it); "
                                  "checked and listed")
                continue
            aside = path.with_name(path.name + ".unlisted")
            os.replace(path, aside)
            self.notes.append(f"{path}: not listed and not the episode this recording would write there; "
                              f"moved aside to {aside.name}")
        self.rows.sort(key=lambda row: row["episode"])

    def _finished_row(self, path: Path, number: int, episode_seed: Callable[[int], int] | None) -> dict | None:
        """The row of a complete, unlisted episode file that this recording wrote; None for anything else."""
        if episode_seed is None:
            return None
        try:
            data = read_regular(path, limit=MAX_EPISODE_BYTES, inside=self.root, error=LogError)
            log = parse_episode(path, data)
        except QrkitError:
            return None
        assert log.terminated is not None and log.truncated is not None and log.outcomes is not None  # all topics
        complete = bool(log.terminated[-1] or log.truncated[-1]) and log.outcomes[-1] in OUTCOMES
        if not complete or log.episode != number or log.episode_seed != episode_seed(number) \
                or log.config.to_dict() != self._config.to_dict() or (msg.QUANTILES in self._topics) != (
                    log.quantiles is not None):
            return None
        return _row_of(data, log)

    def _write_index(self) -> None:
        rewrite = "".join(json.dumps(row, sort_keys=True) + "\n" for row in self.rows)
        write_atomically(self.root / ds.EPISODES, rewrite.encode())  # also drops a torn last line

    def _write_info(self) -> None:
        info = _info(self._config, self._recording, self._stamp, self._topics, self.rows)
        write_atomically(self.root / ds.INFO, info)


def _check_resumable(root: Path, config: SimConfig, recording: dict[str, Any], topics: dict[str, str]) -> None:
    info = ds.read_info(root)
    if isinstance(info.get("recording"), dict) and "derived" in info["recording"]:
        raise ds.DatasetError(f"{root}: made by `qrkit dataset {info['recording']['derived']}` from other datasets, "
                              "not recorded; record into a new folder (and merge the two if you wish)")
    if info.get("episode_format_version") != FORMAT_VERSION:
        raise ds.DatasetError(f"{root}: recorded in episode format {info.get('episode_format_version')!r}, this "
                              f"qrkit writes {FORMAT_VERSION}; record the rest into a new folder (the old "
                              "episodes still read, train and verify)")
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
        "totals": ds.totals(rows),
    }
    return (json.dumps(info, indent=2, sort_keys=True) + "\n").encode()

"""Fill a replay buffer from recorded datasets, refusing logs the agent cannot learn from."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from qrkit.agents.replay import ReplayBuffer
from qrkit.config import SimConfig, check_compatible
from qrkit.errors import QrkitError
from qrkit.log.dataset import open_dataset
from qrkit.log.reader import TRANSITION_TOPICS, EpisodeLog
from qrkit.sim.sensors import SENSORS

LOG_COLUMNS = {sensor.key: sensor.column for sensor in SENSORS.values()}
"""The `EpisodeLog` column that holds each observation key, one array per step (the camera's single frames)."""


def prefill(replay: ReplayBuffer, roots: Sequence[str | Path], sim: SimConfig) -> int:
    """Add every episode of every dataset to `replay`; returns the number of transitions added."""
    added = 0
    sensors = [sensor.name for sensor in SENSORS.values() if sensor.key in replay.observations]
    for root in map(Path, roots):
        dataset = open_dataset(root)
        check_compatible(root, dataset.info["config"], sim, sensors)
        for log in dataset.episodes(TRANSITION_TOPICS):
            # a stranger's file may not match its info.json
            check_compatible(log.path, log.config.to_dict(), sim, sensors)
            # read with TRANSITION_TOPICS: /camera/image, /scan and /qrkit/step are there
            assert log.actions is not None and log.rewards is not None and log.terminated is not None
            replay.add_episode(_observations(log, replay), log.actions[1:], log.rewards[1:], log.terminated[1:])
            added += len(log.actions) - 1
    if roots and added == 0:
        raise QrkitError(f"no transitions in {', '.join(map(str, roots))}")
    return added


def _observations(log: EpisodeLog, replay: ReplayBuffer) -> dict:
    """The log's arrays of the keys the replay stores."""
    columns = {key: getattr(log, LOG_COLUMNS[key]) for key in replay.observations}
    assert all(column is not None for column in columns.values())  # read with TRANSITION_TOPICS
    return columns

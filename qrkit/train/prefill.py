"""Fill a replay buffer from recorded datasets, refusing logs the agent cannot learn from."""

from __future__ import annotations

from pathlib import Path

from qrkit.agents.replay import ReplayBuffer
from qrkit.config import SimConfig
from qrkit.errors import QrkitError
from qrkit.log.dataset import open_dataset
from qrkit.log.reader import TRANSITION_TOPICS

# Config fields that must match between a log and the agent: what the actions mean and what the
# observations look like. Rewards may differ (they are recorded values, the log's own task).
_MUST_MATCH = [
    ("robot", "actions"), ("robot", "control_period"),
    ("camera", "width"), ("camera", "height"), ("camera", "frame_stack"), ("camera", "fov_deg"),
    ("camera", "mount_height"), ("lidar", "beams"), ("lidar", "angle_min_deg"), ("lidar", "angle_max_deg"),
    ("lidar", "range_min"), ("lidar", "range_max"),
]


class DatasetMismatchError(QrkitError):
    """A dataset or checkpoint was made with actions or sensors other than the ones in use."""


def check_compatible(source: Path, recorded: dict, sim: SimConfig) -> None:
    """Refuse `source` (a dataset or checkpoint made with config `recorded`) unless it fits `sim`."""
    ours = sim.to_dict()
    for section, key in _MUST_MATCH:
        part = recorded.get(section) if isinstance(recorded, dict) else None
        theirs = part.get(key) if isinstance(part, dict) else None
        if theirs != ours[section][key]:
            raise DatasetMismatchError(
                f"{source}: made with {section}.{key} = {theirs!r}, but here it is {ours[section][key]!r}; "
                "actions or observations would not mean the same"
            )


def prefill(replay: ReplayBuffer, roots: list[str | Path], sim: SimConfig) -> int:
    """Add every episode of every dataset to `replay`; returns the number of transitions added."""
    added = 0
    for root in map(Path, roots):
        dataset = open_dataset(root)
        check_compatible(root, dataset.info["config"], sim)
        for log in dataset.episodes(TRANSITION_TOPICS):
            check_compatible(log.path, log.config.to_dict(), sim)  # a stranger's file may not match its info.json
            replay.add_episode(log.frames if replay.use_frames else None, log.scans, log.goals,
                               log.actions[1:], log.rewards[1:], log.terminated[1:])
            added += len(log.actions) - 1
    if roots and added == 0:
        raise QrkitError(f"no transitions in {', '.join(map(str, roots))}")
    return added

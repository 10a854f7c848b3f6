"""Fill a replay buffer from recorded datasets, refusing logs the agent cannot learn from."""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from qrkit.agents.agent import build_replay
from qrkit.agents.config import AgentConfig
from qrkit.agents.replay import ReplayBuffer
from qrkit.config import SimConfig, check_compatible
from qrkit.errors import QrkitError
from qrkit.log.dataset import EPISODES, open_dataset
from qrkit.log.reader import TRANSITION_TOPICS, EpisodeLog
from qrkit.sim.sensors import SENSORS

LOG_COLUMNS = {sensor.key: sensor.column for sensor in SENSORS.values()}
"""The `EpisodeLog` column that holds each observation key, one array per step (the camera's single frames)."""


@dataclass(frozen=True)
class LoggedData:
    """What a run's --dataset logs hold, from their checked indexes, and how many of their transitions its replay
    keeps: all of them offline, the newest `replay_size`'s worth live (the replay is a ring)."""

    datasets: tuple[str, ...]
    episodes: int
    transitions: int
    kept: int
    """Transitions in the replay once prefilled."""

    @property
    def observations(self) -> int:
        """Replay slots the episodes take: each stores its first observation besides one per transition."""
        return self.episodes + self.transitions

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "datasets": list(self.datasets)}


def logged_data(roots: Sequence[str | Path], sim: SimConfig, sensors: Collection[str],
                capacity: int | None) -> LoggedData:
    """Count the transitions of the datasets `roots` (each checked to fit `sim` for an agent reading `sensors`),
    and those a replay of `capacity` observations keeps (None: a replay sized to hold them all). A dataset without
    a transition is refused: a run would train on nothing, or on the other datasets without saying so."""
    steps: list[int] = []
    for root in map(Path, roots):
        dataset = open_dataset(root)
        check_compatible(root, dataset.info["config"], sim, sensors)
        if not any(row["steps"] for row in dataset.rows):
            raise QrkitError(f"{root}: no transitions to train from ({len(dataset.rows)} episodes of no step)")
        steps += [row["steps"] for row in dataset.rows]
    transitions = sum(steps)
    return LoggedData(tuple(map(str, roots)), len(steps), transitions,
                      transitions if capacity is None else _kept(steps, capacity))


def _kept(steps: list[int], capacity: int) -> int:
    """Transitions left in a ring of `capacity` observations after adding episodes of `steps` in order: the
    newest `capacity` observations, less each episode's first one among them (a start ends no transition)."""
    kept, room = 0, capacity
    for n in reversed(steps):
        if n + 1 > room:
            return kept + min(room, n)
        kept, room = kept + n, room - n - 1
    return kept


def replay_of(roots: Sequence[str | Path], agent: AgentConfig, sim: SimConfig, seed: int) -> ReplayBuffer:
    """A replay sized to hold every transition of the datasets `roots`, holding them."""
    data = logged_data(roots, sim, agent.sensors, None)
    replay = build_replay(agent, sim, seed=seed, capacity=data.observations)
    prefill(replay, roots, sim)
    return replay


def prefill(replay: ReplayBuffer, roots: Sequence[str | Path], sim: SimConfig) -> int:
    """Add every episode of every dataset to `replay`; returns the number of transitions added."""
    added = 0
    sensors = [sensor.name for sensor in SENSORS.values() if sensor.key in replay.observations]
    for root in map(Path, roots):
        dataset = open_dataset(root)
        check_compatible(root, dataset.info["config"], sim, sensors)
        for row, log in zip(dataset.rows, dataset.episodes(TRANSITION_TOPICS)):
            # a stranger's file may not match its info.json, nor its index row (which sized the replay)
            check_compatible(log.path, log.config.to_dict(), sim, sensors)
            # read with TRANSITION_TOPICS: /camera/image, /scan and /qrkit/step are there
            assert log.actions is not None and log.rewards is not None and log.terminated is not None
            if len(log.actions) - 1 != row["steps"]:
                raise QrkitError(f"{log.path}: {len(log.actions) - 1} steps, and its row in {root / EPISODES} says "
                                 f"{row['steps']}; `qrkit info {root}` lists every problem")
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

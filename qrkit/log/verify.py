"""Re-simulate recorded episodes and check every logged value bit for bit."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qrkit.errors import QrkitError
from qrkit.log import messages as msg
from qrkit.log.dataset import DatasetError, open_dataset
from qrkit.log.reader import READ_TOPICS, EpisodeLog, LogError, read_episode
from qrkit.log.writer import IMPORTED
from qrkit.sim import NavEnv, StepRecord
from qrkit.sim.reward import TERMS


@dataclass(frozen=True)
class Divergence:
    """The first place where a log and its re-simulation differ."""

    path: Path
    step: int
    topic: str
    field: str
    recorded: str
    simulated: str

    def __str__(self) -> str:
        return (f"{self.path}: step {self.step}, {self.topic} {self.field}: "
                f"recorded {self.recorded}, re-simulated {self.simulated}")


VERIFIED_TOPICS = tuple(topic for topic in READ_TOPICS if topic != msg.QUANTILES)
"""What `verify_episode` needs read: /qrkit/quantiles is the agent's, nothing to re-simulate."""


def refuse_imported(where: object, marks: object) -> None:
    """One `LogError` line when `marks` (an episode's metadata, a dataset's info.json `recording`) say the
    episodes were imported from elsewhere: no world was drawn for them, so there is nothing to re-simulate."""
    if isinstance(marks, dict) and IMPORTED in marks:
        raise LogError(f"{where}: imported from {marks[IMPORTED]} (qrkit import): its world (the cubes) is "
                       "unknown, so verify, which re-simulates it, does not apply (the dataset's README.md says more)")


def verify_path(path: str | Path, *, on_start: Callable[[int], None] | None = None,
                on_episode: Callable[[Path, str | None], None] | None = None) -> list[tuple[Path, str | None]]:
    """Verify every episode of `path`, a dataset folder or one episode file: for each, its file and
    None when identical, else the first divergence or why it could not be read, as one line.

    `on_start(count)` is called once the episodes are known, `on_episode(file, problem)` after each."""
    path = Path(path)
    if path.is_dir():
        dataset = open_dataset(path)
        refuse_imported(path, dataset.info.get("recording"))
        if not dataset.rows:
            raise DatasetError(f"{path}: no episodes to verify")
        episodes = [(path / row["file"], functools.partial(dataset.read, row, VERIFIED_TOPICS))
                    for row in dataset.rows]
    else:
        episodes = [(path, functools.partial(read_episode, path, VERIFIED_TOPICS))]
    if on_start is not None:
        on_start(len(episodes))
    results = []
    for file, read in episodes:
        try:
            divergence = verify_episode(read())
            problem = None if divergence is None else str(divergence)
        except QrkitError as exc:
            problem = str(exc)
        results.append((file, problem))
        if on_episode is not None:
            on_episode(file, problem)
    return results


def verify_episode(log: EpisodeLog) -> Divergence | None:
    """Replay the recorded actions from the recorded config and seed; None when identical.

    `log` must hold `VERIFIED_TOPICS`; an imported episode raises `LogError` (see `refuse_imported`)."""
    refuse_imported(log.path, log.metadata)
    assert log.steps is not None and log.actions is not None  # read with VERIFIED_TOPICS
    env = NavEnv(log.config)
    try:
        env.reset(seed=log.episode_seed)
        assert env.world is not None and env.last_record is not None  # set by reset() (and each step)
        if env.world.to_dict() != log.world.to_dict():
            return Divergence(log.path, 0, msg.WORLD_TOPIC, "world", "recorded world", "a different world")
        for k in range(len(log.steps)):
            if k > 0:
                if env.last_record.terminated or env.last_record.truncated:
                    return Divergence(log.path, k, msg.STEP, "step", f"step {k} exists", "episode already ended")
                env.step(int(log.actions[k]))
            found = _compare(log, k, env.last_record)
            if found is not None:
                return found
        record = env.last_record
        if not (record.terminated or record.truncated):
            return Divergence(log.path, record.step, msg.STEP, "step", "the log ends here", "the episode goes on")
    finally:
        env.close()
    return None


def _compare(log: EpisodeLog, k: int, record: StepRecord) -> Divergence | None:
    # read with VERIFIED_TOPICS: /qrkit/step, /camera/image, /scan and /odom are there
    assert log.steps is not None and log.times_ns is not None and log.actions is not None
    assert log.rewards is not None and log.reward_terms is not None and log.terminated is not None
    assert log.truncated is not None and log.outcomes is not None and log.goals is not None
    assert log.path_lengths is not None and log.frames is not None and log.scans is not None
    assert log.poses is not None and log.twists is not None
    x, y, yaw = (float(c) for c in record.pose)
    checks = [
        (msg.STEP, "step", int(log.steps[k]), record.step),
        (msg.STEP, "header.stamp", int(log.times_ns[k]), record.sim_time_ns),
        (msg.STEP, "action", int(log.actions[k]), record.action),
        (msg.STEP, "reward", float(log.rewards[k]), record.reward),
        *((msg.STEP, f"reward_{name}", float(log.reward_terms[name][k]), record.reward_terms[name]) for name in TERMS),
        (msg.STEP, "terminated", bool(log.terminated[k]), record.terminated),
        (msg.STEP, "truncated", bool(log.truncated[k]), record.truncated),
        (msg.STEP, "outcome", log.outcomes[k], record.outcome or ""),
        (msg.STEP, "goal_distance", log.goals[k, 0], record.goal[0]),
        (msg.STEP, "goal_angle", log.goals[k, 1], record.goal[1]),
        (msg.STEP, "path_length", float(log.path_lengths[k]), record.path_length),
        (msg.IMAGE, "data", log.frames[k], record.frame),
        (msg.SCAN, "ranges", log.scans[k], record.scan),
        (msg.ODOM, "pose.pose.position", tuple(log.poses[k, :3]), (x, y, 0.0)),
        (msg.ODOM, "pose.pose.orientation", tuple(log.poses[k, 3:]), msg.yaw_quaternion(yaw)),
        (msg.ODOM, "twist.twist", tuple(log.twists[k]), tuple(record.twist)),
    ]
    for topic, field, recorded, simulated in checks:
        recorded, simulated = np.asarray(recorded), np.asarray(simulated)
        if np.array_equal(recorded, simulated):
            continue
        if recorded.shape != simulated.shape:
            return Divergence(log.path, k, topic, field, f"shape {recorded.shape}", f"shape {simulated.shape}")
        if recorded.ndim:  # name the first element that differs
            index = tuple(int(i) for i in np.argwhere(recorded != simulated)[0])
            field = f"{field}[{', '.join(map(str, index))}]"
            recorded, simulated = recorded[index], simulated[index]
        return Divergence(log.path, k, topic, field, repr(recorded.item()), repr(simulated.item()))
    return None

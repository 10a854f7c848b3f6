"""Re-simulate recorded episodes and check every logged value bit for bit."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qrkit.log import messages as msg
from qrkit.log.reader import EpisodeLog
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


VERIFIED_TOPICS = tuple(msg.TOPIC_TYPES)
"""What `verify_episode` needs read: /qrkit/quantiles is the agent's, nothing to re-simulate."""


def verify_episode(log: EpisodeLog) -> Divergence | None:
    """Replay the recorded actions from the recorded config and seed; None when identical.

    `log` must hold `VERIFIED_TOPICS`."""
    env = NavEnv(log.config)
    try:
        env.reset(seed=log.episode_seed)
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

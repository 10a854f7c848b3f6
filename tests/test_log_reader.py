"""qrkit.log.reader: episodes read back equal what the env produced while recording, exactly."""

from __future__ import annotations

import io
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from qrkit.config import SimConfig, preset
from qrkit.log.reader import EpisodeLog, LogError, read_episode, stack_indices
from qrkit.log.writer import EpisodeWriter
from qrkit.provenance import provenance
from qrkit.rollout.policies import ScriptedPolicy
from qrkit.sim import NavEnv, StepRecord
from qrkit.sim.reward import TERMS

SEED = 7
EPISODE = 2
MAX_STEPS = 25  # the scripted policy needs more on this world: the episode is truncated


def _config() -> SimConfig:
    data = preset("small").to_dict()
    data["episode"]["max_steps"] = MAX_STEPS
    return SimConfig.from_dict(data)


CONFIG = _config()
PERIOD_NS = round(CONFIG.robot.control_period * 1e9)


@dataclass
class Recording:
    path: Path
    records: list[StepRecord]
    observations: list[dict[str, np.ndarray]]  # observation k: after reset (k = 0) or after step k
    actions: list[int]
    rewards: list[float]
    terminated: list[bool]
    truncated: list[bool]
    world: dict


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Recording:
    path = tmp_path_factory.mktemp("reader") / "episode.mcap"
    env = NavEnv(CONFIG)
    try:
        policy = ScriptedPolicy(CONFIG)
        policy.reset(SEED)
        observation, _ = env.reset(seed=SEED)
        rec = Recording(path, [env.last_record], [observation], [], [], [], [], env.world.to_dict())
        stream = io.BytesIO()
        with EpisodeWriter(stream, CONFIG, EPISODE, SEED, env.world, provenance()) as writer:
            writer.write(env.last_record)
            done = False
            while not done:
                action = policy.act(observation)
                observation, reward, terminated, truncated, _ = env.step(action)
                writer.write(env.last_record)
                rec.records.append(env.last_record)
                rec.observations.append(observation)
                rec.actions.append(action)
                rec.rewards.append(reward)
                rec.terminated.append(terminated)
                rec.truncated.append(truncated)
                done = terminated or truncated
        path.write_bytes(stream.getvalue())
    finally:
        env.close()
    assert len(rec.records) == MAX_STEPS + 1 and rec.truncated[-1] and not rec.terminated[-1]
    return rec


@pytest.fixture(scope="module")
def log(recording) -> EpisodeLog:
    return read_episode(recording.path)


# -- whole episode --------------------------------------------------------------------------


def test_step_columns_equal_the_records(log, recording):
    records = recording.records
    assert log.path == recording.path
    np.testing.assert_array_equal(log.steps, np.arange(len(records)))
    assert log.times_ns.tolist() == [r.sim_time_ns for r in records] == [k * PERIOD_NS for k in range(len(records))]
    assert log.actions.tolist() == [-1] + recording.actions == [r.action for r in records]
    assert log.rewards.dtype == np.float64
    assert log.rewards.tolist() == [0.0] + recording.rewards == [r.reward for r in records]
    assert sorted(log.reward_terms) == sorted(TERMS)
    for name in TERMS:
        assert log.reward_terms[name].tolist() == [r.reward_terms[name] for r in records], name
    assert log.terminated.dtype == bool and log.truncated.dtype == bool
    assert log.terminated.tolist() == [r.terminated for r in records]
    assert log.truncated.tolist() == [r.truncated for r in records]
    assert log.truncated.tolist() == [False] * MAX_STEPS + [True]
    assert log.outcomes == [r.outcome or "" for r in records] == [""] * MAX_STEPS + ["timeout"]
    assert log.goals.dtype == np.float32 and log.goals.shape == (len(records), 2)
    assert log.goals.tobytes() == np.stack([r.goal for r in records]).tobytes()
    assert log.path_lengths.tolist() == [r.path_length for r in records]


def test_sensor_columns_equal_the_records(log, recording):
    records = recording.records
    assert log.frames.dtype == np.uint8 and log.frames.shape == (len(records), 80, 80)
    np.testing.assert_array_equal(log.frames, np.stack([r.frame for r in records]))
    assert log.scans.dtype == np.float32 and log.scans.shape == (len(records), 180)
    assert log.scans.tobytes() == np.stack([r.scan for r in records]).astype(np.float32).tobytes()


def test_odometry_columns_equal_the_records(log, recording):
    records = recording.records
    assert log.poses.shape == (len(records), 7)
    assert log.poses[:, 0].tolist() == [r.pose[0] for r in records]
    assert log.poses[:, 1].tolist() == [r.pose[1] for r in records]
    assert log.poses[:, 2].tolist() == [0.0] * len(records)
    expected_q = [[0.0, 0.0, math.sin(r.pose[2] / 2), math.cos(r.pose[2] / 2)] for r in records]
    assert log.poses[:, 3:].tolist() == expected_q
    assert log.twists.shape == (len(records), 2)
    assert log.twists.tolist() == [list(r.twist) for r in records]
    assert log.twists[1:].tolist() == [list(CONFIG.robot.actions[a]) for a in recording.actions]


def test_world_and_properties(log, recording):
    assert log.world.to_dict() == recording.world
    assert log.config == CONFIG
    assert log.config.episode.max_steps == MAX_STEPS
    assert log.episode == EPISODE
    assert log.episode_seed == SEED
    assert log.metadata["format_version"] == "2"


# -- transitions ----------------------------------------------------------------------------


def test_transitions_equal_what_the_env_produced(log, recording):
    transitions = log.transitions(CONFIG.camera.frame_stack)
    n = len(recording.actions)
    assert len(transitions) == n == MAX_STEPS
    obs, nxt = recording.observations[:-1], recording.observations[1:]

    def stacked(key, observations):
        return np.stack([o[key] for o in observations])

    for name, ours, theirs in [
        ("image", transitions.image, stacked("image", obs)),
        ("scan", transitions.scan, stacked("scan", obs)),
        ("goal", transitions.goal, stacked("goal", obs)),
        ("next_image", transitions.next_image, stacked("image", nxt)),
        ("next_scan", transitions.next_scan, stacked("scan", nxt)),
        ("next_goal", transitions.next_goal, stacked("goal", nxt)),
    ]:
        assert ours.dtype == theirs.dtype, name
        assert ours.shape == theirs.shape, name
        assert ours.tobytes() == theirs.tobytes(), name
    assert transitions.image.shape == (n, 4, 80, 80)
    assert transitions.action.tolist() == recording.actions
    assert transitions.reward.tolist() == recording.rewards
    assert transitions.terminated.tolist() == recording.terminated
    assert transitions.truncated.tolist() == recording.truncated


def test_transitions_with_another_stack_depth(log):
    transitions = log.transitions(2)
    assert transitions.image.shape == (MAX_STEPS, 2, 80, 80)
    np.testing.assert_array_equal(transitions.image[0], log.frames[[0, 0]])
    np.testing.assert_array_equal(transitions.image[5], log.frames[[4, 5]])
    np.testing.assert_array_equal(transitions.next_image[0], log.frames[[0, 1]])


def test_transitions_need_the_sensor_topics(recording):
    partial = read_episode(recording.path, topics=["/qrkit/step", "/scan"])
    with pytest.raises(LogError, match="/camera/image"):
        partial.transitions(4)


@pytest.mark.parametrize(
    "count, stack, expected",
    [
        (5, 3, [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4]]),
        (3, 1, [[0], [1], [2]]),
        (2, 4, [[0, 0, 0, 0], [0, 0, 0, 1]]),
        (1, 2, [[0, 0]]),
    ],
)
def test_stack_indices(count, stack, expected):
    assert stack_indices(count, stack).tolist() == expected


# -- filters --------------------------------------------------------------------------------


def test_topic_filter(recording):
    log = read_episode(recording.path, topics=["/scan"])
    assert log.frames is None
    assert log.steps is None and log.actions is None and log.goals is None and log.outcomes is None
    assert log.poses is None and log.twists is None
    assert log.scans.tobytes() == np.stack([r.scan for r in recording.records]).tobytes()
    assert log.world.to_dict() == recording.world and log.episode == EPISODE  # context is always read


@pytest.mark.filterwarnings("ignore:start_time is deprecated:DeprecationWarning")
@pytest.mark.filterwarnings("ignore:end_time is deprecated:DeprecationWarning")
@pytest.mark.parametrize(
    "start, end, expected",
    [
        (3 * PERIOD_NS, 7 * PERIOD_NS, [3, 4, 5, 6]),  # [start, end)
        (3 * PERIOD_NS + 1, 7 * PERIOD_NS + 1, [4, 5, 6, 7]),
        (None, 2 * PERIOD_NS, [0, 1]),
        (20 * PERIOD_NS, None, [20, 21, 22, 23, 24, 25]),
        (0, PERIOD_NS, [0]),
    ],
)
def test_time_filter(recording, start, end, expected):
    log = read_episode(recording.path, start_ns=start, end_ns=end)
    assert log.steps.tolist() == expected
    assert log.times_ns.tolist() == [k * PERIOD_NS for k in expected]
    np.testing.assert_array_equal(log.frames, np.stack([recording.records[k].frame for k in expected]))
    assert log.scans.tobytes() == np.stack([recording.records[k].scan for k in expected]).tobytes()
    assert log.poses[:, 0].tolist() == [recording.records[k].pose[0] for k in expected]
    assert log.actions.tolist() == [recording.records[k].action for k in expected]


def test_time_filter_past_the_end_gives_empty_arrays(recording):
    log = read_episode(recording.path, start_ns=10**15)
    assert len(log.steps) == 0 and len(log.actions) == 0
    assert log.frames.shape[0] == 0 and log.frames.ndim == 3
    assert log.scans.shape[0] == 0 and log.scans.ndim == 2
    assert log.poses.shape == (0, 7)
    assert log.twists.shape == (0, 2)


def test_time_filter_uses_no_deprecated_mcap_api(recording):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        read_episode(recording.path, topics=["/qrkit/step"], start_ns=PERIOD_NS, end_ns=3 * PERIOD_NS)


# -- errors ---------------------------------------------------------------------------------


def test_unknown_topic(recording):
    with pytest.raises(LogError, match="'/camera'") as info:
        read_episode(recording.path, topics=["/scan", "/camera"])
    assert "/camera/image" in str(info.value)  # lists the known topics


def _plain_mcap() -> bytes:
    """A valid MCAP file that is not a qrkit episode."""
    stream = io.BytesIO()
    writer = Writer(stream)
    writer.start(profile="ros2", library="test")
    writer.finish()
    return stream.getvalue()


@pytest.mark.parametrize(
    "name, make",
    [
        ("empty.mcap", lambda data: b""),
        ("text.mcap", lambda data: b"hello, this is not an MCAP file\n" * 4),
        ("short.mcap", lambda data: b"\x89MCAP0\r\n"),
        ("truncated.mcap", lambda data: data[: len(data) // 2]),
        ("tail.mcap", lambda data: data[:-10]),
        ("plain.mcap", lambda data: _plain_mcap()),
    ],
)
def test_not_an_episode_raises_log_error_naming_the_file(recording, tmp_path, name, make):
    path = tmp_path / name
    path.write_bytes(make(recording.path.read_bytes()))
    with pytest.raises(LogError) as info:
        read_episode(path)
    assert str(path) in str(info.value)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(LogError, match="nothing.mcap"):
        read_episode(tmp_path / "nothing.mcap")
    with pytest.raises(LogError) as info:
        read_episode(tmp_path)
    assert str(tmp_path) in str(info.value)

"""The optional /qrkit/quantiles topic: written per state, read back, decoded by rosbags, validated."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from qrkit.config import preset
from qrkit.log import messages as msg
from qrkit.log.cdr import encode
from qrkit.log.dataset import DatasetError, episode_file, read_info, read_rows
from qrkit.log.reader import LogError, read_episode
from qrkit.log.recorder import DatasetAppender, EpisodeFile
from qrkit.log.schema import schema_text
from qrkit.log.validate import inspect_dataset, inspect_episode
from qrkit.log.verify import VERIFIED_TOPICS, verify_episode
from qrkit.provenance import GIT_REVISION_ENV, git_revision, provenance
from qrkit.rollout.policies import ScriptedPolicy
from qrkit.sim import NavEnv

CONFIG = preset("small")
ACTIONS = len(CONFIG.robot.actions)
QUANTILES = 5
SEED = 7  # the scripted policy reaches the goal in a few dozen steps
TYPE = "qrkit_msgs/msg/ActionQuantiles"
SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"
# (step, values, chosen) → what to write instead, or None to write nothing for that state.
Edit = Callable[[int, np.ndarray, int], "tuple[np.ndarray, int] | None"]


def synthetic_quantiles(step: int) -> np.ndarray:
    """A deterministic (actions, quantiles) estimate that differs from step to step and action to action."""
    rng = np.random.default_rng(step)
    return (np.sort(rng.standard_normal((ACTIONS, QUANTILES)), axis=1) + step).astype(np.float32)


@dataclass
class Written:
    path: Path
    steps: int
    values: list[np.ndarray]  # one (actions, quantiles) per state before the last
    chosen: list[int]
    times_ns: list[int]
    row: dict  # for episodes.jsonl


def write_episode(root: Path, *, index: int = 0, seed: int = SEED, quantiles: bool = True,
                  edit: Edit | None = None) -> Written:
    """Drive the scripted policy in the order `qrkit eval --record` does: state, estimate, action."""
    (root / "data").mkdir(parents=True, exist_ok=True)
    env, policy = NavEnv(CONFIG), ScriptedPolicy(CONFIG)
    try:
        observation, _ = env.reset(seed=seed)
        policy.reset(seed)
        episode = EpisodeFile(root, index, seed, CONFIG, env.world, provenance(), quantiles=quantiles)
        episode.write(env.last_record)
        written = Written(root / episode_file(index), 0, [], [], [], {})
        while not (env.last_record.terminated or env.last_record.truncated):
            action, record = policy.act(observation), env.last_record
            estimate = synthetic_quantiles(record.step), action
            if edit is not None:
                estimate = edit(record.step, *estimate)
            if quantiles and estimate is not None:
                values, chosen = estimate
                episode.write_quantiles(record.step, record.sim_time_ns, values, chosen)
                written.values.append(values)
                written.chosen.append(chosen)
                written.times_ns.append(record.sim_time_ns)
            observation, *_ = env.step(action)
            episode.write(env.last_record)
        written.row = episode.close()
        written.steps = env.last_record.step
        return written
    finally:
        env.close()


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Written:
    written = write_episode(tmp_path_factory.mktemp("good"))
    assert 20 <= written.steps <= 60
    return written


def problems_of(path: Path) -> list[str]:
    report = inspect_episode(path)
    return [p.removeprefix(f"{path}: ") for p in report.problems]


def midpoints(n: int) -> np.ndarray:
    return np.array([(2 * i + 1) / (2 * n) for i in range(n)], np.float32)


# -- the schema ---------------------------------------------------------------------------------


def test_schema_parses_with_rosbags_into_the_cdr_fields():
    types = get_types_from_msg(schema_text(TYPE), TYPE)
    assert sorted(types) == ["builtin_interfaces/msg/Time", "qrkit_msgs/msg/ActionQuantiles", "std_msgs/msg/Header"]
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    for dep in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time"):
        assert types[dep] == jazzy.fielddefs[dep]
    names = [name for name, _ in types[TYPE][1]]
    assert names == ["header", "step", "actions", "quantiles", "taus", "values", "chosen"]
    assert [name for name, _ in msg.FIELDS[TYPE]] == ["stamp.sec", "stamp.nanosec", "frame_id", *names[1:]]


def test_schema_regenerates_with_rosbags_but_for_comments():
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(schema_text(TYPE), TYPE))
    lines = (line.split("#", 1)[0].rstrip() for line in schema_text(TYPE).splitlines())
    assert store.generate_msgdef(TYPE, ros_version=2)[0] == "".join(f"{line}\n" for line in lines if line)


def test_topic_lists():
    assert msg.OPTIONAL_TOPIC_TYPES == {"/qrkit/quantiles": TYPE}
    assert msg.topic_types() == msg.topic_types(quantiles=False) == msg.TOPIC_TYPES
    assert msg.topic_types(quantiles=True) == msg.ALL_TOPIC_TYPES == {**msg.TOPIC_TYPES, msg.QUANTILES: TYPE}
    assert list(msg.ALL_TOPIC_TYPES)[-1] == msg.QUANTILES  # registered after the others


# -- writing and reading back --------------------------------------------------------------------


def test_read_back_equals_written(good):
    log = read_episode(good.path)
    q = log.quantiles
    assert len(good.values) == good.steps == len(log.steps) - 1
    np.testing.assert_array_equal(q.step, np.arange(good.steps))
    np.testing.assert_array_equal(q.time_ns, log.times_ns[:-1])
    assert q.time_ns.tolist() == good.times_ns
    assert q.taus.dtype == np.float32 and q.taus.tobytes() == midpoints(QUANTILES).tobytes()
    assert q.values.dtype == np.float32 and q.values.shape == (good.steps, ACTIONS, QUANTILES)
    assert q.values.tobytes() == np.stack(good.values).tobytes()
    assert q.chosen.dtype == np.int32 and q.chosen.tolist() == good.chosen == log.actions[1:].tolist()
    with pytest.raises(AttributeError):
        q.chosen = None  # frozen


def test_topic_filter_and_files_without_the_topic(good, tmp_path):
    assert read_episode(good.path, topics=[msg.STEP]).quantiles is None
    only = read_episode(good.path, topics=[msg.QUANTILES])
    assert only.steps is None and only.quantiles.values.shape == (good.steps, ACTIONS, QUANTILES)
    plain = write_episode(tmp_path, quantiles=False)
    assert read_episode(plain.path).quantiles is None
    assert read_episode(plain.path, topics=[msg.QUANTILES]).quantiles is None
    with pytest.raises(LogError, match="/qrkit/quantiles"):  # the known topics include it
        read_episode(good.path, topics=["/nope"])


def test_messages_follow_their_state_in_the_file(good):
    with good.path.open("rb") as stream:
        messages = [(c.topic, m) for _, c, m in make_reader(stream).iter_messages(log_time_order=False)]
    order = [(topic, m.log_time) for topic, m in messages if topic in (msg.STEP, msg.QUANTILES)]
    period = good.times_ns[1]
    expected = [(msg.STEP, 0)]
    for k in range(1, good.steps + 1):
        expected += [(msg.QUANTILES, (k - 1) * period), (msg.STEP, k * period)]
    assert order == expected
    quantile_messages = [m for topic, m in messages if topic == msg.QUANTILES]
    assert [m.sequence for m in quantile_messages] == list(range(good.steps))
    assert all(m.publish_time == m.log_time for m in quantile_messages)
    assert [m.log_time for _, m in messages] == sorted(m.log_time for _, m in messages)


def test_rosbags_decodes_what_was_written(good):
    with AnyReader([good.path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        [connection] = [c for c in reader.connections if c.topic == msg.QUANTILES]
        assert (connection.msgtype, connection.msgcount) == (TYPE, good.steps)
        decoded = []
        for conn, timestamp, raw in reader.messages(connections=[connection]):
            message = reader.deserialize(raw, conn.msgtype)
            assert bytes(reader.typestore.serialize_cdr(message, conn.msgtype)) == bytes(raw)
            decoded.append((timestamp, message))
    for k, (timestamp, m) in enumerate(decoded):
        assert timestamp == m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == good.times_ns[k]
        assert m.header.frame_id == "base_link"
        assert (m.step, m.actions, m.quantiles, m.chosen) == (k, ACTIONS, QUANTILES, good.chosen[k])
        assert m.taus.dtype == np.float32 and m.taus.tobytes() == midpoints(QUANTILES).tobytes()
        assert m.values.reshape(ACTIONS, QUANTILES).tobytes() == good.values[k].tobytes()


RERUN = Path(sys.executable).parent / "rerun"


@pytest.mark.skipif(not RERUN.exists(), reason=f"no rerun CLI at {RERUN}")
def test_rerun_mcap_check_full(good):
    result = subprocess.run([str(RERUN), "mcap", "check", "--full", str(good.path)], capture_output=True, text=True,
                            timeout=120, env={**os.environ, "RERUN_ANALYTICS": "0"})
    assert result.returncode == 0, result.stdout + result.stderr
    [line] = [line for line in result.stdout.splitlines() if msg.QUANTILES in line]
    assert line.split()[0] == "ok"


def test_same_input_gives_the_same_bytes(good, tmp_path):
    assert write_episode(tmp_path / "again").path.read_bytes() == good.path.read_bytes()
    shifted = write_episode(tmp_path / "shifted", edit=lambda step, values, chosen: (values + 1, chosen))
    assert shifted.path.read_bytes() != good.path.read_bytes()


def test_without_the_topic_the_file_is_todays_to_the_byte(tmp_path, monkeypatch):
    """An episode of the committed sample dataset, rewritten with quantiles=False, is the committed file."""
    monkeypatch.setenv(GIT_REVISION_ENV, "")  # as the sample was recorded
    git_revision.cache_clear()
    try:
        row = read_rows(SAMPLE)[1]
        written = write_episode(tmp_path, index=row["episode"], seed=row["seed"], quantiles=False)
    finally:
        git_revision.cache_clear()
    assert written.path.read_bytes() == (SAMPLE / row["file"]).read_bytes()


def test_verify_says_identical(good):
    assert verify_episode(read_episode(good.path, VERIFIED_TOPICS)) is None


# -- validation ---------------------------------------------------------------------------------


def test_a_file_with_the_topic_is_valid(good):
    report = inspect_episode(good.path)
    assert report.problems == []
    assert report.topics[msg.QUANTILES].type == TYPE
    assert report.topics[msg.QUANTILES].count == good.steps


def test_a_missing_message_is_named(tmp_path):
    written = write_episode(tmp_path, edit=lambda step, values, chosen: None if step == 3 else (values, chosen))
    problems = problems_of(written.path)
    assert f"{msg.QUANTILES}: {written.steps - 1} messages, expected {written.steps} for {written.steps} steps" \
        in problems
    assert any(p.startswith(f"{msg.QUANTILES}: steps are not numbered 0, 1, 2, …") for p in problems)


def test_a_wrong_chosen_action_is_named(tmp_path):
    written = write_episode(tmp_path, edit=lambda step, values, chosen: (values, (chosen + 1) % ACTIONS)
                            if step == 4 else (values, chosen))
    taken = (written.chosen[4] - 1) % ACTIONS
    assert problems_of(written.path) == [
        f"{msg.QUANTILES}: 1 of {written.steps} chosen actions are not the action taken "
        f"(first: step 4 chose {written.chosen[4]}, {msg.STEP} step 5 has action {taken})"
    ]


def test_estimates_for_another_number_of_actions_are_named(tmp_path):
    written = write_episode(tmp_path, edit=lambda step, values, chosen: (values[:-1], chosen))
    assert problems_of(written.path) == [
        f"{msg.QUANTILES}: estimates for [{ACTIONS - 1}] actions, the config has {ACTIONS}"
    ]


@pytest.mark.parametrize(("field", "expected"), [
    ("values", f"{msg.QUANTILES}: {ACTIONS * QUANTILES - 1} values for {ACTIONS} actions × {QUANTILES} quantiles"),
    ("taus", f"{msg.QUANTILES}: {QUANTILES + 1} taus for {QUANTILES} quantiles"),
    ("taus_values", f"{msg.QUANTILES}: taus are not the quantile midpoints (2i+1)/2N for N = {QUANTILES}"),
])
def test_a_wrong_layout_is_named(tmp_path, monkeypatch, field, expected):
    """Payloads whose header counts disagree with their arrays: only another writer makes these."""
    def encode_quantiles(time_ns, step, values, chosen):
        taus, flat = midpoints(QUANTILES), values.reshape(-1)
        if field == "values":
            flat = flat[:-1]
        elif field == "taus":
            taus = np.append(taus, 1.0)
        else:
            taus = taus[::-1]
        sec, nanosec = divmod(time_ns, 1_000_000_000)
        return encode(msg.FIELDS[TYPE], [sec, nanosec, "base_link", step, ACTIONS, QUANTILES, taus, flat, chosen])

    monkeypatch.setattr(msg, "encode_quantiles", encode_quantiles)
    written = write_episode(tmp_path)
    assert problems_of(written.path) == [expected]
    with pytest.raises(LogError, match="quantiles"):
        read_episode(written.path)


def test_a_foreign_schema_on_the_topic_is_named(tmp_path, monkeypatch):
    with monkeypatch.context() as patch:  # a writer that puts Step's schema on the quantile channel
        patch.setitem(msg.OPTIONAL_TOPIC_TYPES, msg.QUANTILES, "qrkit_msgs/msg/Step")
        written = write_episode(tmp_path)
    assert problems_of(written.path) == [
        f"{msg.QUANTILES}: foreign schema 'qrkit_msgs/msg/Step' (qrkit's is '{TYPE}')"
    ]


# -- datasets -----------------------------------------------------------------------------------


def make_dataset(root: Path, *, listed: bool, written: bool, episodes: int = 2) -> Path:
    """A dataset whose info.json lists the topic when `listed`, and whose files have it when `written`."""
    appender = DatasetAppender(root, CONFIG, {"seed": SEED}, provenance(), resume=False, overwrite=True,
                               quantiles=listed)
    for k in range(episodes):
        appender.append(write_episode(root, index=k, seed=SEED + k, quantiles=written).row)
    return root


def test_a_dataset_with_the_topic_is_valid_and_lists_it(tmp_path):
    root = make_dataset(tmp_path / "ds", listed=True, written=True)
    report = inspect_dataset(root)
    assert report.problems == []
    assert json.loads((root / "meta/info.json").read_text())["topics"] == {**msg.TOPIC_TYPES, msg.QUANTILES: TYPE}
    assert report.topics[msg.QUANTILES].count == report.steps
    plain = make_dataset(tmp_path / "plain", listed=False, written=False, episodes=1)
    assert inspect_dataset(plain).problems == []
    assert read_info(plain)["topics"] == msg.TOPIC_TYPES


@pytest.mark.parametrize("listed", [True, False])
def test_files_and_info_json_disagreeing_is_named(tmp_path, listed):
    root = make_dataset(tmp_path / "ds", listed=listed, written=not listed, episodes=1)
    path = root / episode_file(0)
    expected = (f"{path}: has no {msg.QUANTILES} topic, meta/info.json lists it" if listed else
                f"{path}: has a {msg.QUANTILES} topic, meta/info.json does not list it")
    assert inspect_dataset(root).problems == [expected]


def test_resuming_with_or_without_the_topic_is_refused(tmp_path):
    root = make_dataset(tmp_path / "ds", listed=True, written=True, episodes=1)
    with pytest.raises(DatasetError, match="resume with the same options"):
        DatasetAppender(root, CONFIG, {"seed": SEED}, provenance(), resume=True, overwrite=False)
    again = DatasetAppender(root, CONFIG, {"seed": SEED}, provenance(), resume=True, overwrite=False, quantiles=True)
    assert len(again.rows) == 1

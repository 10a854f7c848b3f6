"""Episode format 1 files, recorded before /camera/camera_info, /world and the map, laser and optical
frames existed, still read, validate, rebuild transitions and verify; resuming one is refused.

`tests/data/format-v1` was recorded by qrkit at format 1 (commit b8600d4) with
    QRKIT_GIT_REVISION= qrkit record --out tests/data/format-v1 --config CONFIG --policy scripted \
        --episodes 1 --seed 0
where CONFIG is `world: {size: 10.0, num_obstacles: 5, min_start_goal_distance: 5.0}` and
`episode: {max_steps: 12}`. It must never be regenerated: it stands for files users already have.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from qrkit.config import stored_sim_config
from qrkit.log import messages as msg
from qrkit.log.dataset import DatasetError, open_dataset
from qrkit.log.reader import TRANSITION_TOPICS
from qrkit.log.recorder import DatasetAppender
from qrkit.log.validate import inspect_dataset
from qrkit.log.validate.episode import inspect_bytes
from qrkit.log.verify import VERIFIED_TOPICS, verify_episode
from qrkit.provenance import provenance

OLD = Path(__file__).parent / "data" / "format-v1"
OLD_EPISODE = OLD / "data" / "episode_000000.mcap"


def test_the_fixture_is_a_format_1_file():
    with OLD_EPISODE.open("rb") as stream:
        reader = make_reader(stream)
        [metadata] = [m.metadata for m in reader.iter_metadata() if m.name == "qrkit"]
        topics = {c.topic for c in reader.get_summary().channels.values()}
    assert metadata["format_version"] == "1"
    assert topics == set(msg.topic_types(version=1)) and msg.WORLD not in topics
    assert open_dataset(OLD).info["episode_format_version"] == 1


def test_format_1_validates():
    report = inspect_dataset(OLD)
    assert report.ok, report.problems
    assert not report.notes


def test_format_1_episodes_read_and_rebuild_transitions():
    dataset = open_dataset(OLD)
    log = dataset[0]
    assert log.metadata["format_version"] == "1"
    assert log.frames.shape == (13, 80, 80) and log.scans.shape == (13, 180)
    [transitions] = list(dataset.transitions())
    assert len(transitions) == 12 and transitions.image.shape == (12, 4, 80, 80)
    again = next(dataset.episodes(TRANSITION_TOPICS))  # what `train --dataset` reads
    np.testing.assert_array_equal(again.rewards, log.rewards)


def test_format_1_episodes_verify_against_the_simulator():
    dataset = open_dataset(OLD)
    log = dataset.read(dataset.rows[0], VERIFIED_TOPICS)
    assert verify_episode(log) is None


def test_a_format_1_file_missing_a_format_2_topic_is_fine_and_a_format_2_file_is_not():
    """The required topics follow the file's version: the same bytes marked format 2 lack /world."""
    data = OLD_EPISODE.read_bytes()
    assert inspect_bytes(OLD_EPISODE, data).ok
    needle = b'format_version\x01\x00\x00\x001'  # the metadata entry: key, uint32 length, value
    assert data.count(needle) == 1
    relabelled = inspect_bytes(OLD_EPISODE, data.replace(needle, needle[:-1] + b"2"))
    problems = "\n".join(relabelled.problems)
    assert f"no {msg.WORLD} channel" in problems and f"no {msg.CAMERA_INFO} channel" in problems


def test_resuming_a_format_1_dataset_is_refused(tmp_path):
    root = tmp_path / "old"
    shutil.copytree(OLD, root)
    info = open_dataset(root).info
    config = stored_sim_config(info["config"])
    with pytest.raises(DatasetError, match="episode format 1, this qrkit writes 2; record the rest into a new"):
        DatasetAppender(root, config, info["recording"], provenance(), resume=True, overwrite=False)
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == sorted(p.relative_to(OLD) for p in OLD.rglob("*"))


def test_format_2_messages_are_bounded_and_the_camera_model_checked(tmp_path):
    """A message longer than any qrkit task's is one problem, found before it is decoded (a 300 kB file of
    8 MB camera models once took 5 GB); a camera model other than the config's is a problem too."""
    from qrkit.log.reader import LogError, parse_episode
    from untrusted import _rewrite

    good = (Path(__file__).resolve().parents[1] / "datasets/sample-small/data/episode_000003.mcap").read_bytes()
    long = _rewrite(good, edit_message=lambda topic, data: data + bytes(1 << 20) if topic == msg.CAMERA_INFO else data)
    report = inspect_bytes(tmp_path / "long.mcap", long)
    assert any("/camera/camera_info: a message of" in p and "more than any qrkit file's" in p for p in report.problems)
    with pytest.raises(LogError, match="more than any"):
        parse_episode(tmp_path / "long.mcap", long, topics=[msg.CAMERA_INFO])
    def shifted(topic: str, data: bytes) -> bytes:  # roi.x_offset 1: a model of another region
        return data[:-17] + b"\x01" + data[-16:] if topic == msg.CAMERA_INFO else data

    other = _rewrite(good, edit_message=shifted)
    problems = inspect_bytes(tmp_path / "other.mcap", other).problems
    assert any("messages are not the config's camera model" in p for p in problems), problems

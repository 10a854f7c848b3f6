"""record_dataset: dataset folders, their index, byte determinism, overwrite, resume and crash recovery."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from pathlib import Path

import pytest

import qrkit
from qrkit.config import PAPER_ACTIONS, SimConfig, preset
from qrkit.errors import QrkitError
from qrkit.log.dataset import DatasetError
from qrkit.log.messages import TOPIC_TYPES
from qrkit.log.reader import read_episode
from qrkit.log.validate import inspect_dataset
from qrkit.provenance import provenance
from qrkit.rollout.record import record_dataset
from qrkit.seeding import episode_seed
from qrkit.sim import OUTCOMES

EPISODES = 4
CONFIG = preset("small")
ROW_KEYS = {"episode", "file", "seed", "steps", "return", "outcome", "path_length", "start_goal_distance", "bytes",
            "sha256"}


def record(root: Path, **kwargs):
    options = {"episodes": EPISODES, "seed": 0, "policy": "scripted", **kwargs}
    config = options.pop("config", CONFIG)
    return record_dataset(root, config, **options)


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under root, by relative path."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The reference: 4 scripted episodes, seed 0, one worker."""
    root = tmp_path_factory.mktemp("base") / "dataset"
    rows = record(root)
    return root, rows, snapshot(root)


@pytest.fixture
def copy_of_base(base, tmp_path):
    root = tmp_path / "dataset"
    shutil.copytree(base[0], root)
    return root


# -- what a recording writes -------------------------------------------------------------------


def test_folder_layout(base):
    root, rows, files = base
    assert sorted(files) == [
        *(f"data/episode_{k:06d}.mcap" for k in range(EPISODES)), "meta/episodes.jsonl", "meta/info.json",
    ]


def test_info_json(base):
    root, rows, files = base
    text = files["meta/info.json"].decode()
    info = json.loads(text)
    assert text == json.dumps(info, indent=2, sort_keys=True) + "\n"
    assert info["format"] == "qrkit-dataset"
    assert info["format_version"] == 1
    assert info["episode_format_version"] == 2
    assert info["qrkit_version"] == qrkit.__version__
    assert info["provenance"] == provenance()
    assert info["recording"] == {"seed": 0, "policy": "scripted"}
    assert info["config"] == CONFIG.to_dict()
    assert SimConfig.from_dict(info["config"]) == CONFIG
    assert info["topics"] == TOPIC_TYPES
    actions = info["actions"]
    assert len(actions) == 11
    assert [a["id"] for a in actions] == list(range(11))
    assert [a["paper_action"] for a in actions] == list(range(1, 12))
    assert [(a["linear"], a["angular"]) for a in actions] == list(PAPER_ACTIONS)
    assert info["sensors"] == {
        "camera": {"topic": "/camera/image", "encoding": "mono8", "width": 80, "height": 80, "frame_stack": 4,
                   "fov_deg": 90.0},
        "lidar": {"topic": "/scan", "beams": 180, "angle_min": -math.pi / 2, "angle_max": math.pi / 2,
                  "range_min": 0.1, "range_max": 10.0},
    }


def test_info_totals_are_consistent_with_rows(base):
    root, rows, files = base
    totals = json.loads(files["meta/info.json"])["totals"]
    outcomes = {name: sum(r["outcome"] == name for r in rows) for name in OUTCOMES}
    assert totals == {
        "episodes": EPISODES,
        "steps": sum(r["steps"] for r in rows),
        "outcomes": outcomes,
        "success_rate": outcomes["success"] / EPISODES,
        "bytes": sum(len(files[r["file"]]) for r in rows),
    }
    assert sum(outcomes.values()) == EPISODES


def test_episode_rows(base):
    root, rows, files = base
    lines = files["meta/episodes.jsonl"].decode().split("\n")
    assert lines[-1] == ""  # every row ends with a newline
    assert lines[:-1] == [json.dumps(row, sort_keys=True) for row in rows]
    assert [json.loads(line) for line in lines[:-1]] == rows
    for k, row in enumerate(rows):
        assert set(row) == ROW_KEYS
        assert row["episode"] == k
        assert row["file"] == f"data/episode_{k:06d}.mcap"
        assert row["seed"] == episode_seed(0, k)
        data = files[row["file"]]
        assert row["bytes"] == len(data)
        assert row["sha256"] == hashlib.sha256(data).hexdigest()
    assert len({row["seed"] for row in rows}) == EPISODES


def test_rows_describe_their_episode_files(base):
    root, rows, files = base
    for k, row in enumerate(rows):
        log = read_episode(root / row["file"])
        assert (log.episode, log.episode_seed, log.config) == (k, row["seed"], CONFIG)
        assert row["steps"] == len(log.steps) - 1 == int(log.steps[-1])
        episode_return = 0.0
        for reward in log.rewards[1:].tolist():  # the same order of additions as the recorder
            episode_return += reward
        assert row["return"] == episode_return
        assert row["outcome"] == log.outcomes[-1]
        assert row["outcome"] in OUTCOMES
        assert row["path_length"] == float(log.path_lengths[-1])
        assert row["start_goal_distance"] == log.world.start_goal_distance


def test_returned_rows_equal_the_index(base):
    root, rows, files = base
    assert [json.loads(line) for line in files["meta/episodes.jsonl"].decode().splitlines()] == rows


# -- determinism ---------------------------------------------------------------------------------


def test_two_workers_give_identical_files_and_rows(base, tmp_path):
    rows = record(tmp_path / "parallel", workers=2)
    assert rows == base[1]
    assert snapshot(tmp_path / "parallel") == base[2]


def test_the_same_command_twice_gives_identical_files(base, tmp_path):
    rows = record(tmp_path / "again")
    assert [r["sha256"] for r in rows] == [r["sha256"] for r in base[1]]
    assert snapshot(tmp_path / "again") == base[2]


# -- refusing to clobber -----------------------------------------------------------------------


def test_non_empty_folder_without_resume_or_overwrite(copy_of_base):
    before = snapshot(copy_of_base)
    with pytest.raises(DatasetError) as info:
        record(copy_of_base)
    message = str(info.value)
    assert str(copy_of_base) in message
    assert "not empty" in message and "--resume" in message and "--overwrite" in message
    assert snapshot(copy_of_base) == before


def test_non_empty_non_dataset_folder_is_refused_too(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        record(tmp_path)
    assert snapshot(tmp_path) == {"notes.txt": b"mine"}


def test_overwrite_of_a_non_dataset_folder_is_refused(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "precious.bin").write_bytes(b"\x00\x01")
    (tmp_path / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    with pytest.raises(DatasetError, match="not a qrkit dataset") as info:
        record(tmp_path, overwrite=True)
    assert str(tmp_path) in str(info.value)
    assert snapshot(tmp_path) == before


def test_resume_and_overwrite_together_are_refused(copy_of_base):
    before = snapshot(copy_of_base)
    with pytest.raises(DatasetError, match="either"):
        record(copy_of_base, resume=True, overwrite=True)
    assert snapshot(copy_of_base) == before


def test_a_file_in_place_of_the_folder_is_refused(tmp_path):
    target = tmp_path / "dataset"
    target.write_text("x")
    with pytest.raises(DatasetError, match="not a folder"):
        record(target)


def test_unknown_policy(tmp_path):
    with pytest.raises(QrkitError, match="unknown policy 'greedy'"):
        record(tmp_path / "d", policy="greedy")
    assert not (tmp_path / "d").exists()


def test_overwrite_replaces(copy_of_base):
    seen = []
    rows = record(copy_of_base, overwrite=True, seed=1, episodes=1, on_episode=seen.append)
    assert [r["seed"] for r in rows] == [episode_seed(1, 0)]
    assert seen == rows
    files = snapshot(copy_of_base)
    assert sorted(files) == ["data/episode_000000.mcap", "meta/episodes.jsonl", "meta/info.json"]
    assert files["meta/episodes.jsonl"] == (json.dumps(rows[0], sort_keys=True) + "\n").encode()
    assert hashlib.sha256(files["data/episode_000000.mcap"]).hexdigest() == rows[0]["sha256"]
    info = json.loads(files["meta/info.json"])
    assert info["recording"] == {"seed": 1, "policy": "scripted"}
    assert info["totals"]["episodes"] == 1
    assert read_episode(copy_of_base / "data/episode_000000.mcap").episode_seed == episode_seed(1, 0)


def test_overwrite_with_the_same_options_gives_the_same_dataset(base, copy_of_base):
    rows = record(copy_of_base, overwrite=True)
    assert rows == base[1]
    assert snapshot(copy_of_base) == base[2]


def test_overwrite_of_a_dataset_with_a_readme(base, copy_of_base):
    (copy_of_base / "README.md").write_text("my dataset\n")
    try:
        rows = record(copy_of_base, overwrite=True)
    except DatasetError:
        # refusing is acceptable only if nothing was deleted
        assert snapshot(copy_of_base) == {**base[2], "README.md": b"my dataset\n"}
    else:
        assert rows == base[1]
        assert snapshot(copy_of_base) == {**base[2], "README.md": b"my dataset\n"}


# -- resume ----------------------------------------------------------------------------------


def test_resume_continues_to_the_same_dataset(base, tmp_path):
    root = tmp_path / "dataset"
    first = record(root, episodes=2)
    assert first == base[1][:2]
    seen = []
    rows = record(root, resume=True, on_episode=seen.append)
    assert rows == base[1]
    assert [r["episode"] for r in seen] == [2, 3]
    assert snapshot(root) == base[2]


def test_resume_of_a_complete_dataset_records_nothing(base, copy_of_base):
    seen = []
    rows = record(copy_of_base, resume=True, on_episode=seen.append)
    assert rows == base[1]
    assert seen == []
    assert snapshot(copy_of_base) == base[2]


def test_resume_into_a_missing_folder_starts_it(base, tmp_path):
    rows = record(tmp_path / "new", resume=True)
    assert rows == base[1]
    assert snapshot(tmp_path / "new") == base[2]


def _other_config() -> SimConfig:
    data = preset("small").to_dict()
    data["episode"]["max_steps"] = 100
    return SimConfig.from_dict(data)


@pytest.mark.parametrize(
    "change, words",
    [
        ({"seed": 1}, ["seed 0", "not 1"]),
        ({"policy": "random"}, ["policy 'scripted'", "not 'random'"]),
        ({"config": _other_config()}, ["different config"]),
    ],
)
def test_resume_with_other_options_is_refused(copy_of_base, change, words):
    before = snapshot(copy_of_base)
    with pytest.raises(DatasetError) as info:
        record(copy_of_base, resume=True, episodes=6, **change)
    message = str(info.value)
    assert str(copy_of_base) in message
    for word in words:
        assert word in message
    assert snapshot(copy_of_base) == before


def test_resume_after_a_crash_equals_an_uninterrupted_recording(base, copy_of_base):
    root = copy_of_base
    data = root / "data"
    lines = (root / "meta/episodes.jsonl").read_text().splitlines(keepends=True)
    # killed while appending row 2: rows 0 and 1 complete, row 2 torn (no newline); episode 2's file
    # is finished (renamed, not listed), episode 3 was in flight
    (root / "meta/episodes.jsonl").write_text(lines[0] + lines[1] + lines[2][:25])
    (data / "episode_000003.mcap").unlink()
    (data / "episode_000003.mcap.partial").write_bytes(b"half an episode")
    (root / "meta/info.json.partial").write_bytes(b"{")
    seen, notes = [], []
    rows = record(root, resume=True, on_episode=seen.append, on_note=notes.append)
    assert [r["episode"] for r in seen] == [3]  # episode 2 was checked and listed, not recorded again
    assert len(notes) == 1 and "episode_000002.mcap: finished but not listed" in notes[0]
    assert rows == base[1]
    assert snapshot(root) == base[2]  # the stray info.json.partial is gone too


def test_resume_keeps_every_file_it_did_not_write(base, copy_of_base):
    """Only qrkit's temporaries go; an unlisted file in an episode's name that is not the episode this
    recording would write is moved aside (and recorded afresh), anything else stays untouched."""
    root, data = copy_of_base, copy_of_base / "data"
    rows = (root / "meta/episodes.jsonl").read_text().splitlines(keepends=True)
    (root / "meta/episodes.jsonl").write_text("".join(rows[:2]))
    (data / "episode_000002.mcap").write_bytes(b"a stranger's bytes")
    (data / "episode_000003.mcap").write_bytes(base[2]["data/episode_000001.mcap"])  # another episode's file
    (data / "episode_000009.mcap").write_bytes(b"x")
    (data / "episode_000004.mcap.partial").write_bytes(b"x")
    (data / "README.txt").write_text("notes of mine")
    (data / "notes.mcap.partial").write_text("not qrkit's temporary")
    notes = []
    assert record(root, resume=True, on_note=notes.append) == base[1]
    assert sorted(p.name for p in data.iterdir()) == sorted(
        [f"episode_{k:06d}.mcap" for k in range(EPISODES)]
        + ["episode_000002.mcap.unlisted", "episode_000003.mcap.unlisted", "episode_000009.mcap.unlisted",
           "README.txt", "notes.mcap.partial"])
    assert (data / "README.txt").read_text() == "notes of mine"
    assert (data / "episode_000002.mcap.unlisted").read_bytes() == b"a stranger's bytes"
    assert sum("moved aside" in note for note in notes) == 3
    assert inspect_dataset(root).ok


def test_resume_refuses_a_data_folder_that_is_a_symlink(copy_of_base, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    (copy_of_base / "data").rename(elsewhere)
    (copy_of_base / "data").symlink_to(elsewhere)
    before = sorted(p.name for p in elsewhere.iterdir())
    with pytest.raises(DatasetError, match="symlink"):
        record(copy_of_base, resume=True)
    assert sorted(p.name for p in elsewhere.iterdir()) == before


def test_a_damaged_row_in_the_middle_is_an_error(copy_of_base):
    path = copy_of_base / "meta/episodes.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    lines[1] = lines[1][:20] + "\n"
    path.write_text("".join(lines))
    before = snapshot(copy_of_base)
    with pytest.raises(DatasetError, match="line 2 is not JSON"):
        record(copy_of_base, resume=True)
    assert snapshot(copy_of_base) == before


def test_resume_of_a_non_dataset_folder_deletes_nothing(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "precious.bin").write_bytes(b"\x00\x01")
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError):
        record(tmp_path, resume=True, episodes=1)
    assert snapshot(tmp_path) == {"data/precious.bin": b"\x00\x01", "notes.txt": b"mine"}

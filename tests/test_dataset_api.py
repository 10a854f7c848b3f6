"""qrkit.Dataset: lazy episodes, filters, transitions and the torch view, against the reader itself."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import qrkit
from qrkit.log import DatasetError, read_episode

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"


def test_episodes_and_filters_read_what_the_files_hold():
    dataset = qrkit.Dataset.open(SAMPLE)
    assert len(dataset) == 4 and dataset.config.world.size == 10.0
    for k, log in enumerate(dataset.episodes()):
        alone = read_episode(SAMPLE / f"data/episode_{k:06d}.mcap")
        np.testing.assert_array_equal(log.frames, alone.frames)
        np.testing.assert_array_equal(dataset[k].actions, alone.actions)
    assert [row["episode"] for row in dataset.where(outcome="timeout").rows] == [0]
    seed = dataset.rows[2]["seed"]
    assert [row["episode"] for row in dataset.where(seed=seed).rows] == [2]
    with pytest.raises(DatasetError, match="not one of"):
        dataset.where(outcome="crash")


def test_a_dataset_opens_by_its_path_as_lerobot_and_h5py_open_theirs(tmp_path):
    assert qrkit.Dataset(SAMPLE) == qrkit.Dataset.open(SAMPLE)
    assert qrkit.Dataset(str(SAMPLE)).root == SAMPLE
    with pytest.raises(DatasetError, match="no such folder"):
        qrkit.Dataset(tmp_path / "missing")
    with pytest.raises(TypeError, match="info and rows both"):
        qrkit.Dataset(SAMPLE, info={})


def test_the_torch_view_is_every_transition_in_order():
    dataset = qrkit.Dataset.open(SAMPLE)
    view = dataset.torch(cached_episodes=1)
    assert len(view) == sum(row["steps"] for row in dataset.rows)
    episodes = list(dataset.transitions())
    flat = [(e, t) for e, episode in enumerate(episodes) for t in range(len(episode))]
    for index in (0, 1, len(view) // 2, len(view) - 1, -1):
        e, t = flat[index]
        item = view[index]
        assert torch.equal(item["image"], torch.as_tensor(episodes[e].image[t]))
        assert int(item["action"]) == int(episodes[e].action[t]) and bool(item["terminated"]) == bool(
            episodes[e].terminated[t])
        assert torch.equal(item["next_scan"], torch.as_tensor(episodes[e].next_scan[t]))
    with pytest.raises(IndexError):
        view[len(view)]


def test_a_row_whose_step_count_lies_is_one_error(tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(SAMPLE, root)
    rows = [json.loads(line) for line in (root / "meta/episodes.jsonl").read_text().splitlines()]
    rows[0]["steps"] += 5
    (root / "meta/episodes.jsonl").write_text("".join(json.dumps(row) + "\n" for row in rows))
    view = qrkit.Dataset.open(root).torch()
    with pytest.raises(DatasetError, match="transitions, its row says"):
        view[0]


def test_a_dataset_whose_config_is_not_a_task_is_refused_at_open(tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(SAMPLE, root)
    info = json.loads((root / "meta/info.json").read_text())
    info["config"]["lidar"]["beams"] = 1
    (root / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match="config is not a qrkit task"):
        qrkit.Dataset.open(root)

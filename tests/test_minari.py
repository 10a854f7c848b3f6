"""`qrkit export --format minari`: a Minari dataset that loads back step for step and recovers the task."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import qrkit
from qrkit_cli.main import cli

minari = pytest.importorskip("minari")  # the `minari` extra (in dev)
SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"


def test_a_minari_round_trip_gives_every_step_back(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    result = CliRunner().invoke(cli, ["export", str(SAMPLE), "--out", "qrkit/sample-small-v0"])
    assert result.exit_code == 0, result.output
    assert "4 episodes, 351 steps" in result.output
    exported = minari.load_dataset("qrkit/sample-small-v0")
    dataset = qrkit.Dataset.open(SAMPLE)
    assert exported.total_episodes == len(dataset)
    for episode, transitions, log in zip(exported.iterate_episodes(), dataset.transitions(), dataset.episodes()):
        assert episode.id == log.episode
        np.testing.assert_array_equal(episode.observations["image"][:-1], transitions.image)
        np.testing.assert_array_equal(episode.observations["image"][1:], transitions.next_image)
        np.testing.assert_array_equal(episode.observations["scan"], log.scans)
        np.testing.assert_array_equal(episode.observations["goal"], log.goals.astype(np.float32))
        np.testing.assert_array_equal(episode.actions, transitions.action)
        np.testing.assert_array_equal(episode.rewards, transitions.reward)
        np.testing.assert_array_equal(episode.terminations, transitions.terminated)
        np.testing.assert_array_equal(episode.truncations, transitions.truncated)
    env = exported.recover_environment()
    try:
        assert env.spec.id == "qrkit/Nav-v0"
        assert env.unwrapped.config.to_dict() == dataset.config.to_dict()
        assert env.spec.max_episode_steps == dataset.config.episode.max_steps
        observation, _ = env.reset(seed=dataset.rows[0]["seed"])
        np.testing.assert_array_equal(observation["scan"], dataset[0].scans[0])  # the same world again
    finally:
        env.close()
    description = exported.storage.metadata["description"]
    assert "qrkit" in description and "scripted" in description  # the provenance


def test_export_refuses_an_existing_name_and_a_malformed_one(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    runner = CliRunner()
    assert runner.invoke(cli, ["export", str(SAMPLE), "--out", "sample-v0"]).exit_code == 0
    again = runner.invoke(cli, ["export", str(SAMPLE), "--out", "sample-v0"])
    assert again.exit_code == 2 and "--overwrite" in again.output
    assert runner.invoke(cli, ["export", str(SAMPLE), "--out", "sample-v0", "--overwrite"]).exit_code == 0
    malformed = runner.invoke(cli, ["export", str(SAMPLE), "--out", "not a name"])
    assert malformed.exit_code == 2 and "not a Minari dataset id" in malformed.output


def test_a_relative_minari_datasets_path_is_taken_from_the_working_folder(tmp_path, monkeypatch):
    """Minari joins a relative root onto itself; the export hands it the absolute one, and puts it back."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", "runs/minari")
    result = CliRunner().invoke(cli, ["export", str(SAMPLE), "--out", "qrkit/rel-v0"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "runs/minari/qrkit/rel-v0/data/main_data.hdf5").is_file()
    assert os.environ["MINARI_DATASETS_PATH"] == "runs/minari"


def test_reference_scores_make_minari_normalise_returns(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    runner = CliRunner()
    result = runner.invoke(cli, ["export", str(SAMPLE), "--out", "ref-v0", "--ref-min-score=-19.3",
                                 "--ref-max-score", "18.9"])
    assert result.exit_code == 0, result.output
    exported = minari.load_dataset("ref-v0")
    normalised = minari.get_normalized_score(exported, np.array([-19.3, 18.9, -0.2]))
    np.testing.assert_allclose(normalised, [0.0, 1.0, 0.5], atol=1e-9)  # Minari's scale is 0 to 1
    for args, message in ((["--ref-min-score", "1"], "together"),
                          (["--ref-min-score", "2", "--ref-max-score", "1"], "the minimum first"),
                          (["--ref-min-score", "nan", "--ref-max-score", "1"], "two finite returns")):
        refused = runner.invoke(cli, ["export", str(SAMPLE), "--out", "bad-v0", *args])
        assert refused.exit_code == 2 and message in refused.output and "Traceback" not in refused.output
        assert "bad-v0" not in minari.list_local_datasets()

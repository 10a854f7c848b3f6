"""qrkit record / info / verify through click's runner."""

from __future__ import annotations

import json
import shutil

import pytest
from click.testing import CliRunner

from qrkit_cli.main import cli


def run(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli") / "ds"
    result = run("record", "--out", str(root), "--preset", "small", "--episodes", "3", "--seed", "2")
    assert result.exit_code == 0, result.output
    assert "3 episodes" in result.stdout
    return root


def test_info_summarises_a_valid_dataset(dataset):
    result = run("info", str(dataset))
    assert result.exit_code == 0, result.output
    assert "3 episodes" in result.stdout and "valid:" in result.stdout
    assert "/camera/image" in result.stdout and "sensor_msgs/msg/Image" in result.stdout


def test_info_json(dataset):
    result = run("info", str(dataset), "--json")
    assert result.exit_code == 0
    report = json.loads(result.stdout)
    assert report["ok"] and report["episodes"] == 3 and len(report["episode_reports"]) == 3


def test_info_of_one_episode(dataset):
    result = run("info", str(dataset / "data/episode_000001.mcap"))
    assert result.exit_code == 0
    assert "episode 1" in result.stdout


def test_info_names_a_damaged_file(dataset, tmp_path):
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    victim = copy / "data/episode_000001.mcap"
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    result = run("info", str(copy))
    assert result.exit_code == 1
    assert "INVALID" in result.stdout and "episode_000001.mcap" in result.stdout
    assert "Traceback" not in result.output


def test_verify_identical(dataset):
    result = run("verify", str(dataset))
    assert result.exit_code == 0, result.output
    assert result.stdout.count("identical") == 4  # three files and the closing line


def test_verify_reports_the_first_divergence(dataset, monkeypatch):
    import qrkit.sim.env as env_module

    original = env_module.reward_terms

    def shifted(config, **kwargs):
        terms = original(config, **kwargs)
        terms["smoothness"] += 1e-9
        return terms

    monkeypatch.setattr(env_module, "reward_terms", shifted)
    result = run("verify", str(dataset / "data/episode_000000.mcap"))
    assert result.exit_code == 1
    assert "step 1, /qrkit/step reward" in result.stdout


def test_record_refuses_a_non_empty_folder(dataset):
    result = run("record", "--out", str(dataset), "--preset", "small", "--episodes", "3")
    assert result.exit_code == 2
    assert "--resume" in result.output and "--overwrite" in result.output
    assert "Traceback" not in result.output


def test_record_resume_and_workers_agree(dataset, tmp_path):
    other = tmp_path / "ds"
    result = run("record", "--out", str(other), "--preset", "small", "--episodes", "2", "--seed", "2", "--workers", "2")
    assert result.exit_code == 0, result.output
    result = run("record", "--out", str(other), "--preset", "small", "--episodes", "3", "--seed", "2", "--resume")
    assert result.exit_code == 0, result.output
    assert (other / "meta/episodes.jsonl").read_text() == (dataset / "meta/episodes.jsonl").read_text()

"""The CLI through click's runner: help, version, eval output and one-line errors for bad input."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import qrkit
from qrkit.config import load_config, preset
from qrkit.train.config import load_train_config, train_preset
from qrkit_cli.main import cli


@pytest.fixture
def run():
    def invoke(*args: str):
        return CliRunner().invoke(cli, list(args), catch_exceptions=False)

    return invoke


def test_help_lists_commands(run):
    result = run("--help")
    assert result.exit_code == 0
    assert "eval" in result.output and "config" in result.output


def test_version(run):
    result = run("--version")
    assert result.exit_code == 0
    assert qrkit.__version__ in result.output


def test_eval_prints_a_row_per_policy(run):
    result = run("eval", "random", "scripted", "--preset", "small", "--episodes", "2", "--seed", "3")
    assert result.exit_code == 0, result.output
    table = result.stdout.split("\n\n")[0].splitlines()
    rows = [line.split() for line in table if line.startswith(("random", "scripted"))]
    assert [row[0] for row in rows] == ["random", "scripted"]
    assert all(row[1] == "2" for row in rows)


def test_config_round_trips_through_a_file(run, tmp_path):
    for fmt in ("yaml", "json"):
        result = run("config", "--preset", "small", "--format", fmt)
        assert result.exit_code == 0
        path = tmp_path / f"small.{fmt}"
        path.write_text(result.output)
        assert load_config(path) == preset("small")
    assert json.loads(run("config", "--format", "json").output)["world"]["size"] == 30.0



def test_training_config_round_trips_and_each_kind_names_the_other(run, tmp_path):
    result = run("config", "--preset", "fast", "--training")
    assert result.exit_code == 0, result.output
    training = tmp_path / "fast-train.yaml"
    training.write_text(result.output)
    assert load_train_config(training) == train_preset("fast")
    assert run("config", "--training", "--config", str(training)).output == result.output
    task = tmp_path / "task.yaml"
    task.write_text(run("config", "--preset", "fast").output)
    _assert_one_line_error(run("train", "--out", str(tmp_path / "run"), "--config", str(task)),
                           "task.yaml", "a task config", "config --training")
    _assert_one_line_error(run("config", "--config", str(training)), "fast-train.yaml", "a training config")
    assert not (tmp_path / "run").exists()

def _assert_one_line_error(result, *fragments: str):
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert lines[-1].startswith("Error:"), result.output
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[-1]


def test_unknown_preset(run):
    _assert_one_line_error(run("eval", "random", "--preset", "nope"), "'nope' is not one of", "paper", "small")


def test_unknown_policy(run):
    _assert_one_line_error(run("eval", "sarsa", "--preset", "small"), "unknown policy 'sarsa'")


def test_invalid_config_file_names_the_field(run, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("world:\n  size: -3\n")
    _assert_one_line_error(run("eval", "random", "--config", str(path)), "bad.yaml", "world.size")
    path.write_text("world: {sizee: 3}\n")
    _assert_one_line_error(run("config", "--config", str(path)), "world.sizee", "unknown key")
    path.write_text("world: [unclosed\n")
    _assert_one_line_error(run("config", "--config", str(path)), "bad.yaml", "not valid YAML")


def test_missing_config_file(run, tmp_path):
    _assert_one_line_error(run("config", "--config", str(tmp_path / "absent.yaml")), "absent.yaml", "cannot read")


def test_impossible_worlds(run, tmp_path):
    path = tmp_path / "crowded.json"
    path.write_text(json.dumps({"world": {"size": 10.0, "num_obstacles": 90, "min_start_goal_distance": 5.0}}))
    _assert_one_line_error(run("eval", "random", "--config", str(path), "--episodes", "1"), "90 cubes")
    path.write_text(json.dumps({"world": {"size": 10.0, "min_start_goal_distance": 20.0}}))
    _assert_one_line_error(run("eval", "random", "--config", str(path), "--episodes", "1"), "impossible")


def test_preset_and_config_together(run, tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("{}\n")
    _assert_one_line_error(run("config", "--preset", "small", "--config", str(path)), "not both")

"""Commands behave as users expect: no banner, light imports, progress in log files, one preset
vocabulary, runs that name what changed, extend and overwrite."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from qrkit_cli.main import cli

QRKIT = Path(sys.executable).parent / "qrkit"
BANNER = "pybullet build time"


def _run(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(QRKIT), *args], capture_output=True, text=True, env={**os.environ, **(env or {})})


@pytest.mark.parametrize("args", [
    ["--help"], ["--version"], ["config", "--preset", "small"], ["eval", "--help"],
    ["eval", "scripted", "--preset", "small", "--episodes", "2", "--workers", "2"],
])
def test_no_command_prints_the_pybullet_banner(args):
    result = _run(*args)
    assert result.returncode == 0, result.stderr
    assert BANNER not in result.stdout and BANNER not in result.stderr


@pytest.mark.parametrize(("args", "message"), [
    (["train", "--preset", "nope"], "Error: Invalid value for '--preset': 'nope' is not one of 'paper', 'small', "
                                    "'paper-literal', 'paper-lidar', 'fast'; see 'qrkit train --help'"),
    (["nope"], "Error: No such command 'nope'; see 'qrkit --help'"),
    (["--bogus"], "Error: No such option '--bogus'; see 'qrkit --help'"),
    (["sweep", "run", "--what"], "Error: No such option '--what'; see 'qrkit sweep run --help'"),
    (["eval"], "Error: Missing argument 'POLICY...'; see 'qrkit eval --help'"),
])
def test_a_wrong_command_line_is_one_line_naming_the_help_to_read(args, message):
    result = _run(*args)
    assert (result.returncode, result.stdout, result.stderr) == (2, "", message + "\n")


def test_a_group_without_its_command_still_shows_its_help():
    result = _run("sweep")
    assert result.returncode == 2 and "Commands:" in result.stderr + result.stdout


def test_reading_logs_loads_neither_physics_nor_torch():
    code = ("import sys, qrkit, qrkit.log, qrkit.log.validate, qrkit.sim; "
            "print(sorted(m for m in ('pybullet', 'torch') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]" and BANNER not in result.stdout + result.stderr


def test_off_a_terminal_long_commands_write_status_lines(tmp_path):
    result = _run("train", "--out", str(tmp_path / "run"), "--preset", "fast", "--steps", "1100",
                  env={"QRKIT_PROGRESS_SECONDS": "0"})
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if " train: " in line]
    assert "train: 1000/1100 steps (91%)" in lines[0] and "steps/s, ETA" in lines[0] and "eps" in lines[0]
    assert "train: 1100/1100 steps (100%)" in lines[-1]
    assert "success" in result.stdout and "steps/s" in result.stdout  # the final line: outcome and speed
    result = _run("eval", "scripted", "--preset", "small", "--episodes", "3", env={"QRKIT_PROGRESS_SECONDS": "0"})
    assert "eval: 3/3 episodes (100%)" in result.stderr


def test_one_preset_vocabulary_for_every_command(tmp_path):
    # a training preset where a task is meant is its task; a task preset where a run is meant has Table III's agent
    fast_task = CliRunner().invoke(cli, ["config", "--preset", "fast", "--format", "json"], catch_exceptions=False)
    small_task = CliRunner().invoke(cli, ["config", "--preset", "small", "--format", "json"], catch_exceptions=False)
    assert json.loads(fast_task.output) == json.loads(small_task.output)
    result = CliRunner().invoke(cli, ["train", "--out", str(tmp_path / "run"), "--preset", "small", "--steps", "5"],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    settings = json.loads((tmp_path / "run" / "config.json").read_text())["config"]
    assert settings["sim"]["world"]["size"] == 10.0 and settings["agent"]["observation"] == "camera+lidar"
    commands = (["train", "--out", str(tmp_path / "x")], ["eval", "scripted"], ["config"])
    errors = [CliRunner().invoke(cli, [*command, "--preset", "tiny"]).output.strip() for command in commands]
    assert [error.split("; see ")[1] for error in errors] == [f"'cli {command[0]} --help'" for command in commands]
    assert len({error.split("; see ")[0] for error in errors}) == 1
    assert "'paper', 'small', 'paper-literal', 'paper-lidar', 'fast'" in errors[0]


def test_runs_name_what_changed_extend_and_overwrite(tmp_path):
    run = str(tmp_path / "run")
    base = ["train", "--out", run, "--preset", "fast", "--checkpoint-every", "100"]

    def invoke(*args):
        return CliRunner().invoke(cli, [*base, *args])

    assert invoke("--steps", "200").exit_code == 0
    changed = invoke("--steps", "200", "--seed", "4", "--resume")
    assert changed.exit_code == 2 and "seed (0 then, 4 now)" in changed.output
    extended = invoke("--steps", "300", "--resume")
    assert extended.exit_code == 0, extended.output
    assert "300 steps" in extended.output
    assert json.loads((tmp_path / "run" / "config.json").read_text())["config"]["steps"] == 300
    assert invoke("--steps", "200", "--resume").exit_code == 2  # a smaller budget is no extension
    refused = invoke("--steps", "200")
    assert refused.exit_code == 2 and "--overwrite" in refused.output
    (tmp_path / "run" / "notes.txt").write_text("mine")
    kept = invoke("--steps", "200", "--overwrite")
    assert kept.exit_code == 2 and "notes.txt" in kept.output
    assert (tmp_path / "run" / "notes.txt").read_text() == "mine"
    (tmp_path / "run" / "notes.txt").unlink()
    assert invoke("--steps", "200", "--overwrite").exit_code == 0
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir()) == [
        "step_000000100.pt", "step_000000200.pt"]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "data.csv").write_text("1,2")
    foreign = CliRunner().invoke(cli, ["train", "--out", str(tmp_path / "other"), "--preset", "fast", "--steps", "5",
                                       "--overwrite"])
    assert foreign.exit_code == 2 and "not a run folder" in foreign.output
    assert (tmp_path / "other" / "data.csv").exists()

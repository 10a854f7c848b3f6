"""`qrkit view` through click's runner: where the recording goes, what it prints, one-line errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner
from rerun.chunk import RrdReader

from qrkit_cli.main import cli

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"


@pytest.fixture
def run(tmp_path, monkeypatch):
    """The CLI in an empty folder, with no display (as on CI)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)

    def invoke(*args: str):
        return CliRunner().invoke(cli, ["view", *args], catch_exceptions=False)

    return invoke


def entities(path: Path) -> set[str]:
    return {chunk.entity_path for chunk in RrdReader(path).stream()}


def test_save_writes_the_file_and_says_how_to_open_it(run, tmp_path):
    result = run(str(SAMPLE / "data" / "episode_000003.mcap"), "--save", "one.rrd")
    assert result.exit_code == 0, result.output
    said, command = result.stdout.strip().split("; open it with: ")
    assert said == "one.rrd: 1 episodes on 1 worlds"
    viewer, file = command.rsplit(" ", 1)
    assert file == "one.rrd" and shutil.which(viewer)  # a command that works, activated venv or not
    assert "/worlds/0/map/runs/episode_000003/trajectory" in entities(tmp_path / "one.rrd")
    assert RrdReader(tmp_path / "one.rrd").blueprints()


def test_without_a_display_or_save_it_writes_the_default_file(run, tmp_path):
    result = run(str(SAMPLE))
    assert result.exit_code == 0, result.output
    assert "qrkit-view.rrd: 4 episodes on 4 worlds; open it with: " in result.stdout
    assert result.stdout.strip().endswith("rerun qrkit-view.rrd")
    assert {f"/worlds/{i}/outcome/sample-small" for i in range(4)} <= entities(tmp_path / "qrkit-view.rrd")


def test_no_spawn_saves_even_with_a_display(run, tmp_path, monkeypatch):
    monkeypatch.setenv("DISPLAY", ":99")
    result = run(str(SAMPLE / "data" / "episode_000003.mcap"), "--no-spawn")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "qrkit-view.rrd").exists()


def test_help_names_the_inputs_and_the_default_file(run):
    result = run("--help")
    assert result.exit_code == 0
    for words in ("dataset folder", "episode .mcap", "eval report", "training run", "qrkit-view.rrd", "--spawn"):
        assert words in " ".join(result.output.split())


@pytest.mark.parametrize("args, message", [
    (["missing-folder"], "Error: missing-folder: no such file or folder"),
    (["README.md"], "Error: README.md: not a dataset folder, episode .mcap, eval report .json or training run folder"),
    ([str(SAMPLE), "--save", "no/such/dir/x.rrd"], "Error: no/such/dir/x.rrd: folder no/such/dir does not exist"),
])
def test_bad_input_is_one_line_and_exit_code_2(run, tmp_path, args, message):
    (tmp_path / "README.md").write_text("not a recording")
    result = run(*args)
    assert result.exit_code == 2
    assert result.output.strip() == message  # one line, no traceback
    assert not (tmp_path / "qrkit-view.rrd").exists()


def test_no_path_is_a_usage_error(run):
    result = run()
    assert result.exit_code == 2
    assert "Missing argument 'PATH...'" in result.output

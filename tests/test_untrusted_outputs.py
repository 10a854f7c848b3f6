"""Outputs never written through a stranger's link, never replaced before the new one is complete (issue 25's
data-loss cases): run metrics and sweep logs, temporary files, a checkpoint's metrics count, a Minari
overwrite with a damaged episode."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from qrkit.agents.checkpoint import last_checkpoint
from qrkit.files import write_atomically
from qrkit.train.config import train_preset
from qrkit.train.loop import train
from qrkit.train.run import RunError
from qrkit_cli.main import cli

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"


@pytest.fixture
def run(tmp_path) -> Path:
    """A 60-step fast run with a checkpoint at 30, to resume."""
    config = train_preset("fast")
    config.steps, config.checkpoint_every, config.keep_checkpoints = 60, 30, 0
    train(tmp_path / "run", config.validate(), seed=0)
    return tmp_path / "run"


def resume(root: Path) -> None:
    config = train_preset("fast")
    config.steps, config.checkpoint_every, config.keep_checkpoints = 90, 30, 0
    train(root, config.validate(), seed=0, resume=True)


def test_a_resumed_run_never_cuts_the_file_its_metrics_link_points_at(run, tmp_path):
    precious = tmp_path / "precious.txt"
    precious.write_text("the user's notes\n" * 1000)
    (run / "metrics.jsonl").unlink()
    (run / "metrics.jsonl").symlink_to(precious)
    with pytest.raises(RunError, match="metrics.jsonl: a symlink; qrkit does not write through links"):
        resume(run)
    assert precious.read_text() == "the user's notes\n" * 1000


@pytest.mark.parametrize("count", [10**12, "12", 2.5])
def test_a_checkpoints_metrics_count_beyond_the_file_or_not_a_count_is_one_line(run, count):
    checkpoint = last_checkpoint(run)
    payload = torch.load(checkpoint, weights_only=True)
    payload["metrics_bytes"] = count
    torch.save(payload, checkpoint)
    size = (run / "metrics.jsonl").stat().st_size
    result = CliRunner().invoke(cli, ["train", "--out", str(run), "--preset", "fast", "--steps", "90",
                                      "--checkpoint-every", "30", "--resume"])
    assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
    assert "metrics" in result.output
    assert (run / "metrics.jsonl").stat().st_size == size  # no terabyte of sparse file


def test_a_temporary_name_that_is_a_link_is_replaced_not_written_through(tmp_path):
    target = tmp_path / "theirs.txt"
    target.write_text("keep")
    (tmp_path / "report.json.partial").symlink_to(target)
    write_atomically(tmp_path / "report.json", b"{}")
    assert target.read_text() == "keep" and (tmp_path / "report.json").read_bytes() == b"{}"


def test_a_sweep_never_appends_through_a_linked_log(tmp_path):
    spec = Path(__file__).resolve().parents[1] / "examples" / "sweeps" / "smoke.yaml"
    root = tmp_path / "sweep"
    theirs = tmp_path / "theirs.log"
    theirs.write_text("mine\n")
    root.mkdir()
    # a fresh sweep folder holds nothing; the link goes where the first cell's log will be, after the spec
    first = CliRunner().invoke(cli, ["sweep", "run", str(spec), "--out", str(root)], catch_exceptions=False)
    assert first.exit_code == 0, first.output
    cell = root / "cells" / "d3qn-seed0"
    (cell / "eval.json").unlink()  # unfinished again: the rerun appends to its log
    (cell / "cell.log").unlink()
    (cell / "cell.log").symlink_to(theirs)
    again = CliRunner().invoke(cli, ["sweep", "run", str(spec), "--out", str(root)])
    assert again.exit_code == 2 and "cell.log: a symlink; qrkit does not write through links" in again.output
    assert theirs.read_text() == "mine\n"


def test_a_minari_overwrite_that_fails_leaves_the_previous_dataset(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    runner = CliRunner()
    assert runner.invoke(cli, ["export", str(SAMPLE), "--out", "qrkit/sample-v0"]).exit_code == 0
    damaged = tmp_path / "damaged"
    shutil.copytree(SAMPLE, damaged)
    episode = damaged / json.loads((damaged / "meta" / "episodes.jsonl").read_text().splitlines()[2])["file"]
    episode.write_bytes(episode.read_bytes()[:5000])  # cut short
    failed = runner.invoke(cli, ["export", str(damaged), "--out", "qrkit/sample-v0", "--overwrite"])
    assert failed.exit_code == 2 and failed.output.count("\n") == 1, failed.output
    assert minari.load_dataset("qrkit/sample-v0").total_episodes == 4  # still the first export
    assert not list((tmp_path / "minari" / "qrkit").glob(".*qrkit-replaced"))


def test_eval_replaces_its_report_only_with_overwrite_and_never_through_a_link(tmp_path):
    out = tmp_path / "report.json"
    out.write_text("an earlier report")
    args = ["eval", "scripted", "--preset", "small", "--episodes", "1", "--out", str(out)]
    refused = CliRunner().invoke(cli, args)
    assert refused.exit_code == 2 and "exists; choose another --out or pass --overwrite" in refused.output
    assert out.read_text() == "an earlier report"
    link = tmp_path / "link.json"
    link.symlink_to(out)
    linked = CliRunner().invoke(cli, [*args[:-1], str(link), "--overwrite"])
    assert linked.exit_code == 2 and "is not a regular file" in linked.output
    assert CliRunner().invoke(cli, [*args, "--overwrite"]).exit_code == 0
    assert json.loads(out.read_text())["format"] == "qrkit-eval-report"


@pytest.mark.parametrize("name, text, message", [
    ("dup.yaml", "world:\n  size: 10\n  num_obstacles: 3\n  size: 12\n",
     "the key 'size' is given twice in one mapping (again on line 4)"),
    ("dup.json", '{"world": {"size": 10, "size": 12}}', "the key 'size' is given twice in one object"),
])
def test_a_config_giving_a_key_twice_is_refused_naming_it(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    result = CliRunner().invoke(cli, ["config", "--config", str(path)])
    assert result.exit_code == 2 and message in result.output and result.output.count("\n") == 1


@pytest.mark.parametrize("line, message", [
    ("eval: {step_budget: 100000000000000}", "eval.step_budget: must be in [1, 100000000]"),
    ("eval: {step_budget: 1.0e+14}", "eval.step_budget: expected an integer"),
    ("seeds: {start: 100000000000000000000000000000, count: 2}", "seeds.start: must be in [0, "),
    ("eval: {seed: " + "9" * 400 + "}", "eval.seed: must be in [0, 9223372036854775807]"),
])
def test_a_sweep_spec_bounds_what_it_would_run_before_anything_runs(tmp_path, line, message):
    spec = tmp_path / "spec.yaml"
    base = {"task": "task: {preset: fast}", "algorithms": "algorithms: [d3qn]", "seeds": "seeds: [0]"}
    key = line.split(":")[0]
    spec.write_text("\n".join([*(text for name, text in base.items() if name != key), line]) + "\n")
    result = CliRunner().invoke(cli, ["sweep", "run", str(spec), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and message in result.output and result.output.count("\n") == 1, result.output
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args", [["train", "--out", "r", "--seed", "1" + "0" * 29],
                                  ["eval", "scripted", "--step-budget", "1" + "0" * 14]])
def test_numeric_options_beyond_what_can_run_are_one_line(args, tmp_path):
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2 and result.output.count("\n") == 1 and "is not in the range" in result.output

"""Training: runs end to end, resume after a real SIGKILL is exact, offline from logs, bad inputs."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from killing import kill_when
from qrkit.agents.checkpoint import CheckpointError, load_checkpoint
from qrkit.log.dataset import read_rows
from qrkit.log.validate import inspect_dataset
from qrkit_cli.main import cli

QRKIT = Path(sys.executable).parent / "qrkit"
# A short fast-preset run: 1200 steps, learning from step 1000 (the preset's learning_starts), the
# target synced at 1000 (every 500 steps): the checkpoint at 1100 holds a target cache mid-period.
RUN = ["--preset", "fast", "--steps", "1200", "--checkpoint-every", "100", "--seed", "3"]


def last_weights(run_dir: Path) -> dict:
    return load_checkpoint(run_dir / (run_dir / "last").read_text().strip())["agent"]["online"]


def without_timing(path: Path) -> list[dict]:
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    for row in rows:
        row.pop("steps_per_s", None)
    return rows


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("train") / "whole"
    result = CliRunner().invoke(cli, ["train", "--out", str(root), *RUN, "--record", str(root / "episodes")],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return root


def test_a_run_writes_config_metrics_and_checkpoints(uninterrupted):
    settings = json.loads((uninterrupted / "config.json").read_text())
    assert settings["config"]["steps"] == 1200 and settings["seed"] == 3
    payload = load_checkpoint(uninterrupted / (uninterrupted / "last").read_text().strip())
    assert payload["step"] == 1200 and payload["updates"] == 201
    rows = without_timing(uninterrupted / "metrics.jsonl")
    assert any(row["kind"] == "episode" for row in rows)
    assert [row["step"] for row in rows if row["kind"] == "train"] == [1000, 1200]
    assert len(list((uninterrupted / "checkpoints").glob("*.pt"))) == 2  # older ones are dropped


def test_info_summarises_a_run_from_its_folder(uninterrupted):
    rows = without_timing(uninterrupted / "metrics.jsonl")
    episodes = [row for row in rows if row["kind"] == "episode"]
    result = CliRunner().invoke(cli, ["info", str(uninterrupted), "--json"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert (summary["step"], summary["steps"], summary["checkpoint"]) == (1200, 1200, "checkpoints/step_000001200.pt")
    assert sum(summary["outcomes"].values()) == len(episodes)
    assert [(s["start"], s["end"]) for s in summary["stretches"]] == [(k, k + 120) for k in range(0, 1200, 120)]
    for stretch in summary["stretches"]:
        ended = [row["outcome"] for row in episodes if stretch["start"] < row["step"] <= stretch["end"]]
        assert sum(stretch["outcomes"].values()) == len(ended)
        assert all(stretch["outcomes"][name] == ended.count(name) for name in set(ended))
    last = [row for row in rows if row["kind"] == "train"][-1]
    assert summary["latest"] == {key: last[key] for key in ("step", "success_rate", "loss", "q_mean", "q_bound",
                                                           "q_above_bound", "dead_units", "feature_norm", "epsilon")}
    text = CliRunner().invoke(cli, ["info", str(uninterrupted)], catch_exceptions=False).output
    assert text.startswith(f"{uninterrupted}: qrkit training run, 1200 of 1200 steps (100%), last checkpoint ")
    assert "latest (step 1200): success " in text and f"Q {last['q_mean']:.3g} (" in text and ", eps " in text
    assert len(text.splitlines()) == 2 + 1 + 10 + 1  # heading, episodes, table header, 10 stretches, latest


def test_info_on_a_strangers_run_folder_is_one_line_or_leaves_out_what_it_cannot_trust(uninterrupted, tmp_path):
    import os

    def info(root, *extra):
        return CliRunner().invoke(cli, ["info", str(root), *extra])

    def copy(name, lines=(), *, drop_metrics=False):
        root = tmp_path / name
        shutil.copytree(uninterrupted, root, ignore=shutil.ignore_patterns("episodes"))
        with (root / "metrics.jsonl").open("a") as stream:
            stream.writelines(line + "\n" for line in lines)
        return root

    genuine = json.loads(info(uninterrupted, "--json").output)
    foreign = [json.dumps({"kind": "episode", "step": step, "outcome": "success"})
               for step in ("soon", 7.0, True, -3, 10**400, 1201)]
    foreign += [json.dumps({"kind": "episode", "step": 5, "outcome": outcome})
                for outcome in (3, "a\n\x1b[31mred", "x" * 99)]
    foreign.append(json.dumps({"kind": "train", "step": 1200, "loss": None, "q_mean": 10**400}))  # not a number of ours
    foreign.append(json.dumps({"kind": "train", "step": 1200, "loss": None, "success_rate": "x", "q_mean": "many",
                               "epsilon": float("nan")}))
    root = copy("foreign", foreign)
    result = info(root, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output, parse_constant=lambda name: pytest.fail(f"{name} in strict JSON"))
    assert (summary["outcomes"], summary["step"], summary["skipped"]) == (genuine["outcomes"], 1200, len(foreign) - 1)
    assert summary["latest"] == {"step": 1200, "loss": None, "success_rate": None, "q_mean": None, "epsilon": None}
    text = info(root).output
    assert "latest (step 1200): success - (last 100 episodes), loss -, Q -, eps -" in text
    assert f"note: {len(foreign) - 1} rows of metrics.jsonl left out" in text and "\x1b" not in text

    for name, line in [("nested", '{"step": 1, "x": ' + "[" * 100000 + "]" * 100000 + "}"),
                       ("long", json.dumps({"step": 1, "x": "y" * 100000}))]:
        result = info(copy(name, [line, line]))
        assert result.exit_code == 2 and len(result.output.splitlines()) == 1, (name, result.output)
    assert info(copy("torn", ['{"step": 1, "x": ' + "[" * 30000])).exit_code == 0  # a torn last line, nested

    fifo = copy("fifo")
    (fifo / "metrics.jsonl").unlink()
    os.mkfifo(fifo / "metrics.jsonl")
    result = info(fifo)
    assert result.exit_code == 2 and "not a regular file" in result.output and len(result.output.splitlines()) == 1

    gone = copy("gone")
    (gone / "last").write_text("checkpoints/step_000000999.pt\n")
    assert "last checkpoint checkpoints/step_000000999.pt (missing)" in info(gone).output

    settings = json.loads((root / "config.json").read_text())
    for steps in ("many", 0, 10**11):
        settings["config"]["steps"] = steps
        (root / "config.json").write_text(json.dumps(settings))
        result = info(root)
        assert result.exit_code == 2 and "no step budget" in result.output and len(result.output.splitlines()) == 1


def test_replay_q_script_reads_a_checkpoint_against_its_replay(uninterrupted):
    checkpoint = uninterrupted / (uninterrupted / "last").read_text().strip()
    script = Path(__file__).parents[1] / "results" / "paper" / "replay_q.py"
    result = subprocess.run([sys.executable, str(script), str(checkpoint)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    replay = load_checkpoint(checkpoint)["replay"]
    rewards = replay["rewards"].numpy()[replay["steps"].numpy() >= 1]
    lines = result.stdout.splitlines()
    assert lines[0] == f"{checkpoint}: step 1200, replay of {len(rewards)} transitions, " \
                       f"{int((rewards >= 20).sum())} with the goal reward"
    assert lines[1].startswith("  Q(s, a) of the actions taken: mean ")
    assert lines[2].startswith(f"  largest reward in the replay {rewards.max():.2f}: no discounted return above "
                               f"{max(rewards.max(), 0) / 0.01:.2f} (gamma 0.99)")


def test_sigkill_then_resume_gives_the_same_weights(uninterrupted, tmp_path, weights_digest):
    root = tmp_path / "killed"
    record = ["--record", str(root / "episodes")]
    # Kill once learning has started and the checkpoint before the last exists: the run is then on its
    # way to the final one (100 steps, about half a second here), whatever the machine's speed.
    kill_when([str(QRKIT), "train", "--out", str(root), *RUN, *record],
              lambda: (root / "last").exists() and "step_000001100" in (root / "last").read_text(),
              what="training")
    result = subprocess.run([str(QRKIT), "train", "--out", str(root), *RUN, *record, "--resume"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert weights_digest(last_weights(root)) == weights_digest(last_weights(uninterrupted))
    assert without_timing(root / "metrics.jsonl") == without_timing(uninterrupted / "metrics.jsonl")
    # The episodes logged with --record are the same files, none lost or doubled by the kill.
    assert read_rows(root / "episodes") == read_rows(uninterrupted / "episodes")
    assert inspect_dataset(root / "episodes").ok


def test_a_run_resumed_before_its_first_checkpoint_logs_its_rows_once(uninterrupted, tmp_path):
    root = tmp_path / "early"
    args = ["train", "--out", str(root), *RUN]
    assert CliRunner().invoke(cli, args, catch_exceptions=False).exit_code == 0
    # as if killed before the first checkpoint: the folder and some rows, no checkpoint
    for path in [*(root / "checkpoints").iterdir(), root / "last"]:
        path.unlink()
    assert CliRunner().invoke(cli, [*args, "--resume"], catch_exceptions=False).exit_code == 0
    assert without_timing(root / "metrics.jsonl") == without_timing(uninterrupted / "metrics.jsonl")


def test_checkpoints_load_without_running_code(uninterrupted):
    path = uninterrupted / (uninterrupted / "last").read_text().strip()
    torch.load(path, weights_only=True)  # raises if anything but tensors and plain data is inside


def test_damaged_and_foreign_checkpoints_are_refused(tmp_path, uninterrupted):
    good = uninterrupted / (uninterrupted / "last").read_text().strip()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[:1000])
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, foreign)
    for path, message in ((cut, "not a loadable checkpoint"), (foreign, "not a qrkit checkpoint"),
                          (tmp_path / "absent.pt", "no such checkpoint")):
        with pytest.raises(CheckpointError, match=message):
            load_checkpoint(path)


def test_offline_training_from_a_dataset(tmp_path):
    runner = CliRunner()
    dataset = tmp_path / "ds"
    assert runner.invoke(cli, ["record", "--out", str(dataset), "--preset", "small", "--episodes", "3"]).exit_code == 0
    result = runner.invoke(cli, ["train", "--out", str(tmp_path / "run"), "--preset", "fast", "--steps", "20",
                                 "--dataset", str(dataset), "--offline"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    payload = load_checkpoint(tmp_path / "run" / (tmp_path / "run" / "last").read_text().strip())
    assert payload["updates"] == 20 and payload["episodes"] == 0 and payload["prefilled"] > 0


def test_a_dataset_with_other_sensors_is_refused(tmp_path):
    runner = CliRunner()
    config = tmp_path / "task.yaml"
    config.write_text("world: {size: 10.0, num_obstacles: 5, min_start_goal_distance: 5.0}\n"
                      "episode: {max_steps: 50}\nlidar: {beams: 90}\n")
    dataset = tmp_path / "ds"
    assert runner.invoke(cli, ["record", "--out", str(dataset), "--config", str(config), "--episodes",
                               "1"]).exit_code == 0
    result = runner.invoke(cli, ["train", "--out", str(tmp_path / "run"), "--preset", "fast", "--steps", "5",
                                 "--dataset", str(dataset), "--offline"])
    assert result.exit_code == 2
    assert "lidar.beams" in result.output and "Traceback" not in result.output


def test_a_checkpoint_drives_record_and_eval(uninterrupted, tmp_path):
    runner = CliRunner()
    result = runner.invoke(cli, ["eval", str(uninterrupted), "random", "--preset", "small", "--episodes", "2"],
                           catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert str(uninterrupted) in result.stdout or "checkpoints" in result.stdout
    result = runner.invoke(cli, ["record", "--out", str(tmp_path / "ds"), "--preset", "small", "--episodes", "2",
                                 "--policy", str(uninterrupted)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert inspect_dataset(tmp_path / "ds").ok
    other = tmp_path / "other-lidar.yaml"
    other.write_text("world: {size: 10.0, num_obstacles: 5, min_start_goal_distance: 5.0}\nlidar: {beams: 90}\n")
    result = runner.invoke(cli, ["eval", str(uninterrupted), "--config", str(other), "--episodes", "1"])
    assert result.exit_code == 2 and "lidar.beams" in result.output and "Traceback" not in result.output


def test_offline_without_a_dataset_and_resume_without_a_run(tmp_path):
    runner = CliRunner()
    result = runner.invoke(cli, ["train", "--out", str(tmp_path / "a"), "--preset", "fast", "--offline"])
    assert result.exit_code == 2 and "--dataset" in result.output
    result = runner.invoke(cli, ["train", "--out", str(tmp_path / "b"), "--preset", "fast", "--resume"])
    assert result.exit_code == 2 and "no run to resume" in result.output


def test_a_camera_only_run_trains_and_its_checkpoint_drives(tmp_path):
    config = tmp_path / "camera.yaml"
    config.write_text("sim: {world: {size: 10.0, num_obstacles: 5, min_start_goal_distance: 5.0},"
                      " episode: {max_steps: 40}}\n"
                      "agent: {observation: camera, learning_starts: 32, replay_size: 200, hidden: 32, quantiles: 4}\n"
                      "steps: 60\ncheckpoint_every: 60\nlog_every: 30\n")
    runner, run = CliRunner(), tmp_path / "run"
    result = runner.invoke(cli, ["train", "--out", str(run), "--config", str(config)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    payload = load_checkpoint(run / (run / "last").read_text().strip())
    assert payload["updates"] == 60 - 32 + 1
    online = payload["agent"]["online"]
    assert any(name.startswith("camera.") for name in online) and not any(name.startswith("lidar.") for name in online)
    result = runner.invoke(cli, ["eval", str(run), "--episodes", "1"], catch_exceptions=False)
    assert result.exit_code == 0, result.output


def test_the_logged_loss_and_q_are_the_means_over_the_interval(tmp_path, monkeypatch):
    from qrkit.agents.agent import Agent
    from qrkit.train.config import train_preset
    from qrkit.train.loop import train

    updates = []
    update = Agent.update

    def recording_update(self, batch, gamma):
        updates.append(update(self, batch, gamma))
        return updates[-1]

    monkeypatch.setattr(Agent, "update", recording_update)
    config = train_preset("fast")
    config.steps, config.checkpoint_every, config.log_every = 1200, 1200, 100
    train(tmp_path / "run", config, seed=0)
    rows = [row for row in without_timing(tmp_path / "run" / "metrics.jsonl") if row["kind"] == "train"]
    # Updates run from step 1000 (learning_starts), one per step: the row at 1000 has one, then 100 each.
    assert [row["step"] for row in rows] == list(range(100, 1300, 100))
    assert all(row[key] != row[key] for row in rows[:9] for key in ("loss", "q_mean"))  # NaN: no update yet
    assert (rows[9]["loss"], rows[9]["q_mean"]) == (updates[0].loss, updates[0].q_mean)
    for k, row in enumerate(rows[10:]):
        interval = updates[1 + 100 * k:1 + 100 * (k + 1)]
        assert len(interval) == 100
        for key in ("loss", "q_mean"):
            values = [getattr(u, key) for u in interval]
            assert row[key] == pytest.approx(sum(values) / 100, rel=1e-12)
            assert row[key] != values[-1]  # not the last batch's


def test_threads_sets_torch_threads(tmp_path):
    before = torch.get_num_threads()
    try:
        for threads in (2, 1):
            result = CliRunner().invoke(cli, ["train", "--out", str(tmp_path / f"t{threads}"), "--preset", "fast",
                                              "--steps", "5", "--threads", str(threads)], catch_exceptions=False)
            assert result.exit_code == 0, result.output
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(before)
    assert "--threads" in CliRunner().invoke(cli, ["train", "--help"]).output


def test_exported_weights_act_as_the_checkpoint_does(uninterrupted, tmp_path):
    import numpy as np

    from qrkit.config import preset
    from qrkit.rollout.checkpoint_policy import CheckpointPolicy

    out = tmp_path / "weights.pt"
    result = CliRunner().invoke(cli, ["export-weights", str(uninterrupted), "--out", str(out)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    full = uninterrupted / (uninterrupted / "last").read_text().strip()
    assert out.stat().st_size < full.stat().st_size / 20  # no replay, optimizer or RNG states
    payload = load_checkpoint(out)
    assert payload["weights_only"] and "replay" not in payload and "optimizer" not in payload["agent"]
    config = preset("small")
    rng = np.random.default_rng(0)
    observation = {"image": np.zeros((4, 80, 80), np.uint8),
                   "scan": rng.uniform(0.1, 10, 180).astype(np.float32), "goal": np.array([4.0, 0.3], np.float32)}
    a, b = CheckpointPolicy(full, config), CheckpointPolicy(out, config)
    np.testing.assert_array_equal(a.quantiles(observation), b.quantiles(observation))
    assert b.step == a.step == 1200
    result = CliRunner().invoke(cli, ["eval", str(out), "--preset", "small", "--episodes", "1"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    # Never over a file unasked, nor over the checkpoint itself, a symlink or a device even when asked;
    # never into a missing folder.
    link = tmp_path / "link.pt"
    link.symlink_to(out)
    for target, overwrite in ((out, []), (full, ["--overwrite"]), (link, ["--overwrite"]),
                              (Path("/dev/null"), ["--overwrite"]), (tmp_path / "no" / "w.pt", [])):
        result = CliRunner().invoke(cli, ["export-weights", str(uninterrupted), "--out", str(target), *overwrite])
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert load_checkpoint(full)["replay"] and link.is_symlink() and Path("/dev/null").is_char_device()
    # A run does not resume from weights alone.
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text((uninterrupted / "config.json").read_text())
    (run / "checkpoints").mkdir()
    shutil.copy(out, run / "checkpoints/step_000000100.pt")
    (run / "last").write_text("checkpoints/step_000000100.pt\n")
    result = CliRunner().invoke(cli, ["train", "--out", str(run), *RUN, "--record", str(uninterrupted / "episodes"),
                                      "--resume"])
    assert result.exit_code == 2 and "weights alone" in result.output, result.output
    # Nor from a file outside its folder that `last` names.
    (run / "last").write_text(str(out) + "\n")
    result = CliRunner().invoke(cli, ["train", "--out", str(run), *RUN, "--record", str(uninterrupted / "episodes"),
                                      "--resume"])
    assert result.exit_code == 2 and "not a checkpoint in checkpoints/" in result.output, result.output

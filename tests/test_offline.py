"""Learning from logs: the objectives (CQL, BC) on a bandit whose logs cover two actions, every logged transition in
the replay, evaluation while training, and bad input refused in one line with nothing written."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from qrkit.agents.agent import Agent, build_replay
from qrkit.agents.replay import ObservationSpec, ReplayBuffer
from qrkit.errors import ConfigError, QrkitError
from qrkit.eval import evaluate, summarize
from qrkit.log.dataset import Dataset
from qrkit.train.config import train_preset
from qrkit.train.loop import train
from qrkit.train.prefill import _kept, logged_data, prefill
from qrkit_cli.main import cli

GOOD, POOR = 3, 0  # the two actions the bandit's logs take: GOOD pays 1, POOR 0
LOGGED_GOOD = 0.7  # the logs' share of GOOD


def bandit(objective: str, *, cql_alpha: float = 1.0, updates: int = 200) -> tuple[np.ndarray, Agent, ReplayBuffer]:
    """Q(s, ·) after `updates` offline updates from logs of a one-step task that take GOOD 70 % of the time and
    POOR otherwise, never any of the other 9 actions; the agent and its replay."""
    config = train_preset("fast")
    config.agent = dataclasses.replace(config.agent, per=False, learning_rate=3e-3, objective=objective,
                                       cql_alpha=cql_alpha)
    agent, replay = Agent(config.agent, config.sim, seed=0), build_replay(config.agent, config.sim, seed=0)
    observation = {"scan": np.full(180, 5.0, np.float32), "goal": np.array([3.0, 0.0], np.float32)}
    rng = np.random.default_rng(0)
    for _ in range(400):
        action = GOOD if rng.random() < LOGGED_GOOD else POOR
        replay.start_episode(observation)
        replay.add(action, float(action == GOOD), observation, terminated=True)
    for _ in range(updates):
        agent.update(replay.sample(32, beta=1.0), gamma=0.99)
    return agent.quantiles(observation).mean(-1), agent, replay


def test_td_alone_leaves_actions_the_logs_never_took_where_initialisation_put_them():
    q, *_ = bandit("td")
    assert q[GOOD] == pytest.approx(1.0, abs=0.15) and q[POOR] == pytest.approx(0.0, abs=0.15)
    unlogged = np.delete(q, [GOOD, POOR])
    # nothing corrects them: initialisation and generalisation put them anywhere, here some above POOR
    assert unlogged.max() > q[POOR] + 0.05


def test_cql_values_actions_the_logs_never_took_below_the_logged_ones():
    td, *_ = bandit("td")
    q, *_ = bandit("cql", cql_alpha=1.0)
    unlogged = np.delete(q, [GOOD, POOR])
    assert unlogged.max() < q[POOR] < q[GOOD]
    assert q.argmax() == GOOD
    assert unlogged.mean() < np.delete(td, [GOOD, POOR]).mean() - 0.5


def test_behaviour_cloning_learns_the_logged_action_shares():
    q, *_ = bandit("bc", updates=300)
    shares = torch.softmax(torch.from_numpy(q), 0).numpy()
    assert shares[GOOD] == pytest.approx(LOGGED_GOOD, abs=0.08)
    assert shares[POOR] == pytest.approx(1 - LOGGED_GOOD, abs=0.08)
    assert q.argmax() == GOOD


def test_the_held_out_signals_of_a_bandit_are_its_closed_forms():
    q, agent, replay = bandit("td")
    batch = replay.sample_uniform(400, np.random.default_rng(1))  # every transition: all first, all terminal
    signals = agent.held_out(batch, gamma=0.99, chunk=64)
    # greedy is GOOD, which the logs took 70 % of the time; every state is a start, valued max_a Q = Q(GOOD)
    assert signals.action_agreement == pytest.approx(np.mean(batch.action == GOOD))
    assert signals.initial_value == pytest.approx(float(q.max()), rel=1e-5)
    # TD error: the target is the reward alone (terminal); the quantile Huber loss against it, averaged
    z = agent.quantiles({"scan": batch.observation["scan"][0], "goal": batch.observation["goal"][0]})
    tau = agent.tau.numpy()
    expected = []
    for action, reward in zip(batch.action, batch.reward):
        u = reward - z[action]  # (N,) one target sample
        huber = np.where(np.abs(u) <= 1, 0.5 * u**2, np.abs(u) - 0.5)
        expected.append(float((np.abs(tau - (u < 0)) * huber).sum()))
    assert signals.td_error == pytest.approx(np.mean(expected), rel=1e-4)


# -- the data -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    """Six scripted episodes of the small task."""
    root = tmp_path_factory.mktemp("offline") / "scripted"
    result = CliRunner().invoke(cli, ["record", "--out", str(root), "--preset", "small", "--policy", "scripted",
                                      "--episodes", "6", "--seed", "4"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return root


def small_run(**changes):
    config = train_preset("fast")
    agent = {key[len("agent."):]: value for key, value in changes.items() if key.startswith("agent.")}
    config.agent = dataclasses.replace(config.agent, **agent)
    return dataclasses.replace(config, **{k: v for k, v in changes.items() if not k.startswith("agent.")}).validate()


def test_offline_trains_on_every_logged_transition_whatever_the_replay_size(logs, tmp_path):
    total = sum(row["steps"] for row in Dataset(logs).rows)
    config = small_run(**{"agent.replay_size": 64, "steps": 40, "checkpoint_every": 40})
    result = train(tmp_path / "run", config, datasets=[logs], offline=True)
    assert total > 64 and len(result.replay) == total == result.state.prefilled
    data = json.loads((tmp_path / "run" / "config.json").read_text())["data"]
    assert data == {"datasets": [str(logs)], "episodes": 6, "transitions": total, "kept": total}
    info = CliRunner().invoke(cli, ["info", str(tmp_path / "run")])
    assert f"data: {total} transitions in 6 episodes of {logs}; the replay kept {total}" in info.output


def test_a_live_prefill_larger_than_the_replay_says_what_it_keeps(logs, tmp_path):
    config = small_run(**{"agent.replay_size": 100, "agent.learning_starts": 32, "steps": 5, "checkpoint_every": 5})
    notes: list[str] = []
    train(tmp_path / "run", config, datasets=[logs], on_note=notes.append)
    data = json.loads((tmp_path / "run" / "config.json").read_text())["data"]
    total = sum(row["steps"] for row in Dataset(logs).rows)
    assert data["transitions"] == total and data["kept"] < total
    assert notes == [f"note: the replay (agent.replay_size 100) keeps the newest {data['kept']} of the {total} "
                     f"transitions in {logs}"]
    replay = build_replay(config.agent, config.sim, seed=0)
    prefill(replay, [logs], config.sim)
    assert len(replay) == data["kept"] == logged_data([logs], config.sim, config.agent.sensors, 100).kept
    assert "(the newest: the replay is a ring" in CliRunner().invoke(cli, ["info", str(tmp_path / "run")]).output


@pytest.mark.parametrize("seed", range(20))
def test_kept_counts_what_the_ring_keeps(seed):
    rng = np.random.default_rng(seed)
    steps = [int(n) for n in rng.integers(0, 12, size=rng.integers(1, 8))]
    capacity = int(rng.integers(1, 40))
    ring = ReplayBuffer(capacity, {"x": ObservationSpec((1,), np.float32)}, prioritized=False)
    for n in steps:
        ring.add_episode({"x": np.zeros((n + 1, 1), np.float32)}, np.zeros(n, np.int64), np.zeros(n, np.float32),
                         np.zeros(n, np.bool_))
    assert _kept(steps, capacity) == len(ring)


# -- evaluation while training ------------------------------------------------------------------------


def eval_rows(root: Path) -> list[dict]:
    rows = [json.loads(line) for line in (root / "metrics.jsonl").read_text().splitlines()]
    return [row for row in rows if row["kind"] == "eval"]


@pytest.fixture(scope="module")
def evaluated(logs, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("evaluated") / "run"
    config = small_run(steps=60, checkpoint_every=30, keep_checkpoints=0, eval_episodes=3, eval_every=20,
                       **{"agent.objective": "cql"})
    train(root, config, datasets=[logs], offline=True)
    return root


def test_an_offline_run_evaluates_as_qrkit_eval_does_and_trains_the_same_numbers(evaluated, logs, tmp_path,
                                                                                  weights_digest):
    rows = eval_rows(evaluated)
    assert [(row["step"], row["updates"], row["episodes"], row["seed"]) for row in rows] == [
        (20, 20, 3, 5000), (40, 40, 3, 5000), (60, 60, 3, 5000)]
    config = small_run(steps=60, checkpoint_every=30, **{"agent.objective": "cql"})
    [evaluation] = evaluate(config.sim, [str(evaluated / "checkpoints" / "step_000000060.pt")], 3, 5000)
    expected = dataclasses.asdict(summarize(evaluation.evaluated))
    assert {key: rows[-1][key] for key in expected if key != "rounds"} == {
        key: value for key, value in expected.items() if key != "rounds"}
    plain = train(tmp_path / "plain", config, datasets=[logs], offline=True)
    assert weights_digest(plain.agent.online.state_dict()) == weights_digest(
        torch.load(evaluated / "checkpoints" / "step_000000060.pt", weights_only=True)["agent"]["online"])
    info = CliRunner().invoke(cli, ["info", str(evaluated)]).output
    assert "held-out success by step: 20 " in info and "latest evaluation: held-out success" in info


def test_a_resumed_run_evaluates_each_step_once(evaluated, logs, tmp_path):
    root = tmp_path / "run"
    shutil.copytree(evaluated, root)
    # as if killed after the evaluation at step 40 but before the checkpoint at 60: back to step 30's checkpoint
    (root / "checkpoints" / "step_000000060.pt").unlink()
    (root / "last").write_text("checkpoints/step_000000030.pt\n")
    config = small_run(steps=60, checkpoint_every=30, keep_checkpoints=0, eval_episodes=3, eval_every=20,
                       **{"agent.objective": "cql"})
    train(root, config, datasets=[logs], offline=True, resume=True)
    assert eval_rows(root) == eval_rows(evaluated)


# -- bad input ----------------------------------------------------------------------------------------------


def refused(args: list[str]) -> str:
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1, result.output
    return result.output


@pytest.mark.parametrize("alpha", ["-1", "nan", "inf"])
def test_an_impossible_cql_alpha_is_one_line(alpha, logs, tmp_path):
    output = refused(["train", "--out", str(tmp_path / "run"), "--preset", "fast", "--dataset", str(logs),
                      "--offline", "--objective", "cql", "--cql-alpha", alpha, "--steps", "5"])
    assert "cql_alpha" in output and not (tmp_path / "run").exists()


def test_behaviour_cloning_live_is_one_line(tmp_path):
    output = refused(["train", "--out", str(tmp_path / "run"), "--preset", "fast", "--objective", "bc",
                      "--steps", "5"])
    assert "--offline" in output and not (tmp_path / "run").exists()


def test_a_dataset_without_transitions_is_one_line(logs, tmp_path):
    empty = tmp_path / "empty"  # as a recording killed before its first episode ended leaves it
    shutil.copytree(logs, empty)
    shutil.rmtree(empty / "data")
    (empty / "meta" / "episodes.jsonl").write_text("")
    assert len(Dataset(empty)) == 0
    output = refused(["train", "--out", str(tmp_path / "run"), "--preset", "fast", "--dataset", str(empty),
                      "--offline", "--steps", "5"])
    assert "no transitions" in output and not (tmp_path / "run").exists()


def test_logs_too_large_for_memory_are_refused_with_the_figure(logs, tmp_path, monkeypatch):
    monkeypatch.setattr("qrkit.agents.agent.available_memory", lambda: 1000)
    config = small_run(steps=5, checkpoint_every=5)
    with pytest.raises(ConfigError, match=r"a replay of \d+ observations \(the datasets' episodes and transitions\) "
                                          r"take .* GiB once the replay fills, and this machine has 0.0 GiB "
                                          r"available; train from fewer"):
        train(tmp_path / "run", config, datasets=[logs], offline=True)
    assert not (tmp_path / "run").exists()


def test_an_evaluation_that_would_drive_too_long_is_refused():
    with pytest.raises(ConfigError, match="eval_episodes: .* evaluations of 5000 episodes"):
        small_run(steps=30000, eval_every=100, eval_episodes=5000)
    with pytest.raises(QrkitError, match="eval_episodes"):
        small_run(eval_episodes=-1)


def test_held_out_logs_give_their_signals_at_every_evaluation(logs, tmp_path):
    train_part, val_part = Dataset(logs).split(0.5, seed=0)
    train_part.save(tmp_path / "train")
    val_part.save(tmp_path / "val")
    config = small_run(steps=40, checkpoint_every=40, eval_every=20)
    train(tmp_path / "run", config, datasets=[tmp_path / "train"], validation=[tmp_path / "val"], offline=True)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    held = [row for row in rows if row["kind"] == "held_out"]
    transitions = sum(row["steps"] for row in Dataset(tmp_path / "val").rows)
    assert [(row["step"], row["transitions"]) for row in held] == [(20, transitions), (40, transitions)]
    assert all(0 <= row["action_agreement"] <= 1 and row["td_error"] > 0 for row in held)
    assert json.loads((tmp_path / "run" / "config.json").read_text())["validation"] == [str(tmp_path / "val")]
    info = CliRunner().invoke(cli, ["info", str(tmp_path / "run")]).output
    assert f"latest on {transitions} held-out logged transitions at step 40: TD error" in info
    output = refused(["train", "--out", str(tmp_path / "again"), "--preset", "fast", "--offline", "--steps", "5",
                      "--dataset", str(tmp_path / "train"), "--validation", str(tmp_path / "train")])
    assert "given as --dataset and as --validation" in output and not (tmp_path / "again").exists()


# -- which offline signal to trust: bench/bench_offline_signals.py ---------------------------------------------


def test_the_signal_ranking_is_spearmans_rho(logs, tmp_path):
    import subprocess
    import sys

    from scipy.stats import spearmanr

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    try:
        from bench_offline_signals import spearman
    finally:
        sys.path.pop(0)
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 5, 30).tolist(), rng.normal(size=30).tolist()  # ties in x
    assert spearman(x, y) == pytest.approx(spearmanr(x, y).statistic)
    # a smoke run on a run that evaluated and kept two checkpoints, against held-out logs
    config = small_run(steps=40, checkpoint_every=20, keep_checkpoints=0, eval_episodes=2, eval_every=20,
                       **{"agent.objective": "bc"})
    train(tmp_path / "run", config, datasets=[logs], offline=True)
    held_out = Dataset(logs).where(episodes=range(2)).save(tmp_path / "held")
    result = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / "bench" /
                                                 "bench_offline_signals.py"), str(tmp_path / "run"), "--dataset",
                             str(held_out.root), "--states", "16"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "2 checkpoints of 1 runs" in result.stdout and "action_agreement" in result.stdout


def test_probe_gives_the_held_out_signals_of_a_full_checkpoint_only(evaluated, logs, tmp_path):
    from qrkit.train.probe import probe_checkpoint

    report = probe_checkpoint(evaluated, dataset=logs, states=64)
    assert report.held_out is not None and 0 <= report.held_out["action_agreement"] <= 1
    output = CliRunner().invoke(cli, ["probe", str(evaluated), "--dataset", str(logs), "--states", "64"]).output
    assert "on them as held-out logs: TD error" in output
    weights = tmp_path / "weights.pt"
    assert CliRunner().invoke(cli, ["export-weights", str(evaluated), "--out", str(weights)]).exit_code == 0
    assert probe_checkpoint(weights, dataset=logs, states=64).held_out is None


# -- after a review: what broke, and what a stranger's files could do ------------------------------------------


def test_an_offline_run_probes_from_its_own_replay(evaluated):
    from qrkit.train.probe import probe_checkpoint

    report = probe_checkpoint(evaluated, states=64)
    assert report.source == "replay" and report.held_out is None


def test_a_resumed_offline_run_needs_the_logs_it_started_from(logs, tmp_path):
    grown = tmp_path / "grown"
    shutil.copytree(logs, grown)
    config = small_run(steps=40, checkpoint_every=20)
    train(tmp_path / "run", config, datasets=[grown], offline=True)
    config = small_run(steps=60, checkpoint_every=20)
    assert CliRunner().invoke(cli, ["record", "--out", str(grown), "--preset", "small", "--policy", "scripted",
                                    "--episodes", "7", "--seed", "4", "--resume"]).exit_code == 0
    with pytest.raises(QrkitError, match=r"not the logs the run started from \(\d+ transitions in 6 episodes then, "
                                         r"\d+ in 7 now\)"):
        train(tmp_path / "run", config, datasets=[grown], offline=True, resume=True)


def test_an_index_that_undercounts_its_episodes_is_refused(logs, tmp_path):
    lying = tmp_path / "lying"
    shutil.copytree(logs, lying)
    index = lying / "meta" / "episodes.jsonl"
    rows = [json.loads(line) for line in index.read_text().splitlines()]
    index.write_text("".join(json.dumps({**row, "steps": row["steps"] - 1}) + "\n" for row in rows))
    with pytest.raises(QrkitError, match=f"steps, and its row in .* says {rows[0]['steps'] - 1}"):
        train(tmp_path / "run", small_run(steps=5, checkpoint_every=5), datasets=[lying], offline=True)


def test_logs_smaller_than_a_batch_are_refused(logs, tmp_path):
    tiny = Dataset(logs).where(episodes=range(1)).save(tmp_path / "tiny")
    config = small_run(steps=5, checkpoint_every=5, **{"agent.batch_size": 64})
    with pytest.raises(QrkitError, match="fewer than a batch of 64"):
        train(tmp_path / "run", config, datasets=[tiny.root], offline=True)


def test_long_runs_are_not_capped_by_evaluations_they_do_not_make():
    small_run(steps=6_000_000, checkpoint_every=100_000, log_every=1000)  # 1200 would-be evaluations, none made
    with pytest.raises(ConfigError, match="eval_every: 5000 makes 1200 evaluations"):
        small_run(steps=6_000_000, checkpoint_every=100_000, log_every=1000, eval_episodes=1)


def test_a_strangers_dataset_names_do_not_reach_info(evaluated, tmp_path):
    root = tmp_path / "run"
    shutil.copytree(evaluated, root)
    settings = json.loads((root / "config.json").read_text())
    settings["data"] = {"datasets": ["x\nlatest (step 3): success 100% forged"], "episodes": 1, "transitions": 2,
                        "kept": 2}
    (root / "config.json").write_text(json.dumps(settings))
    output = CliRunner().invoke(cli, ["info", str(root)]).output
    assert "forged" not in output and "data:" not in output


def test_cql_alpha_without_cql_is_one_line(tmp_path):
    output = refused(["train", "--out", str(tmp_path / "run"), "--preset", "fast", "--cql-alpha", "2", "--steps", "5"])
    assert "--objective cql" in output


def test_the_committed_offline_table_regenerates_and_is_the_results_pages():
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    result = subprocess.run([sys.executable, str(root / "bench" / "offline_table.py"), "report",
                             str(root / "results" / "offline-fast")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout == (root / "results" / "offline-fast" / "report.txt").read_text()
    assert result.stdout.strip() in (root / "docs" / "results.md").read_text()


def test_standing_still_earns_nothing_under_table_ii():
    """Why an offline agent's greedy loops stand still (docs/results.md, "Learning from logs"): stopping costs 0, a
    collision -20, so an agent that values every move below 0 stops, and the repeated observation keeps it there."""
    from qrkit.config import preset

    class Still:
        name, distributional, sha256 = "still", False, None

        def reset(self, seed):
            pass

        def act(self, observation):
            return STOP

        def decide(self, observation):
            return STOP, None

        def describe(self):
            return {"kind": "test"}

    small = preset("small")
    STOP = small.robot.actions.index((0.0, 0.0))
    [evaluation] = evaluate(small, [Still()], 3, 1000)
    assert [(r.outcome, r.steps, r.episode_return, r.loop) for r in evaluation.evaluated] == [
        ("timeout", small.episode.max_steps, 0.0, True)] * 3


# -- a policy of one's own from the command line: module:factory ------------------------------------------------

FACTORY_MODULE = '''
class Ahead:
    name, distributional, sha256 = "ahead", False, None

    def __init__(self, config):
        speeds = config.robot.actions
        self.action = max(range(len(speeds)), key=lambda i: (speeds[i][0], -abs(speeds[i][1])))

    def reset(self, seed):
        pass

    def act(self, observation):
        return self.action

    def decide(self, observation):
        return self.action, None

    def describe(self):
        return {"kind": "mine"}


def make_ahead(config):
    return Ahead(config)


def make_nothing(config):
    return object()


def make_broken(config):
    raise RuntimeError("no such robot")
'''


def test_a_module_factory_policy_evaluates_like_a_checkpoint_in_worker_processes(tmp_path):
    import subprocess
    import sys

    (tmp_path / "mypolicies.py").write_text(FACTORY_MODULE)
    qrkit = Path(sys.executable).parent / "qrkit"
    env = {**__import__("os").environ, "PYTHONPATH": str(tmp_path)}
    run = [str(qrkit), "eval", "mypolicies:make_ahead", "scripted", "--preset", "small", "--episodes", "4",
           "--seed", "0"]
    one = subprocess.run([*run, "--out", str(tmp_path / "one.json")], capture_output=True, text=True, env=env)
    two = subprocess.run([*run, "--workers", "2", "--out", str(tmp_path / "two.json")], capture_output=True,
                         text=True, env=env)
    assert one.returncode == 0 and two.returncode == 0, one.stderr[-2000:] + two.stderr[-2000:]
    first, second = (json.loads((tmp_path / name).read_text()) for name in ("one.json", "two.json"))
    assert first["per_episode"] == second["per_episode"] and "mypolicies:make_ahead" in first["aggregate"]
    assert "scripted vs mypolicies:make_ahead (paired by world" in one.stdout  # compared as a checkpoint is
    for spec, message in (("mypolicies:make_nothing", "returned no Policy"), ("mypolicies:make_broken",
                                                                             "raised RuntimeError: no such robot"),
                          ("mypolicies:absent", "mypolicies has no absent"),
                          ("nomodule:make", "cannot import nomodule")):
        bad = subprocess.run([str(qrkit), "eval", spec, "--preset", "small", "--episodes", "1"], capture_output=True,
                             text=True, env=env)
        assert bad.returncode == 2 and message in bad.stderr and "Traceback" not in bad.stderr, bad.stderr

"""`qrkit eval` end to end: the JSON report, paired worlds, workers, rounds, --record, --plot, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from qrkit.config import preset
from qrkit.eval import evaluate
from qrkit.eval.report import EvalReport, ReportError, build_report, read_report, write_report
from qrkit.log.dataset import read_rows
from qrkit.log.reader import read_episode
from qrkit.log.validate import inspect_dataset
from qrkit.log.verify import VERIFIED_TOPICS, verify_episode
from qrkit.palette import RUN_COLOURS
from qrkit.rollout.metrics import LOOP_STEPS, is_loop
from qrkit.seeding import episode_seed
from qrkit.sim import NavEnv
from qrkit.sim.world import World, seeded_world
from qrkit.train.config import train_preset
from qrkit.train.loop import train
from qrkit.typed import plain
from qrkit_cli.main import cli


@pytest.fixture(scope="module")
def agent(tmp_path_factory) -> Path:
    """An untrained fast-preset agent (50 steps, no updates): a real checkpoint, quickly."""
    config = train_preset("fast")
    config.steps = config.checkpoint_every = 50
    root = tmp_path_factory.mktemp("eval") / "agent"
    train(root, config, seed=0)
    return root


@pytest.fixture(scope="module")
def typed_report(agent) -> EvalReport:
    evaluations = evaluate(preset("small"), ["random", "scripted", str(agent)], 4, 2, step_budget=150)
    return build_report(preset("small"), evaluations, seed=2, step_budget=150, resamples=500)


@pytest.fixture(scope="module")
def report(typed_report) -> dict:
    """The report as its JSON file holds it."""
    return plain(typed_report)


def run(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_the_report_holds_what_docs_eval_report_md_lists(report, typed_report, agent, tmp_path):
    assert set(report) == {"format", "format_version", "provenance", "config", "seed", "episodes", "step_budget",
                           "epsilon", "bootstrap", "policies", "worlds", "per_episode", "aggregate", "comparison"}
    assert report["epsilon"] == 0.0
    assert set(report["provenance"]["machine"]) == {"cpu", "kernels"}
    assert {"model", "flags"} <= set(report["provenance"]["machine"]["cpu"])
    assert [p["name"] for p in report["policies"]] == ["random", "scripted", str(agent)]
    checkpoint = report["policies"][2]
    assert checkpoint["kind"] == "checkpoint" and len(checkpoint["sha256"]) == 64 and checkpoint["step"] == 50
    for name, episodes in report["per_episode"].items():
        assert [e["episode"] for e in episodes] == [0, 1, 2, 3]
        for e in episodes:
            assert len(e["path"]) == e["steps"] + 1
            assert e["avoidance_path"] == pytest.approx(e["path_length"] - e["shortest_path_length"])
        rounds = report["aggregate"][name]["rounds"]
        assert rounds["steps"] <= 150
        assert rounds["rounds"] == rounds["goals"] + rounds["collisions"] + rounds["timeouts"]
    assert [c["policy"] for c in report["comparison"]] == ["scripted", str(agent)]
    assert {c["baseline"] for c in report["comparison"]} == {"random"}
    assert set(report["comparison"][0]["metrics"]) == {"route_length", "avoidance_path", "pace", "success_rate",
                                                      "spl", "rounds", "goals"}
    for name, episodes in report["per_episode"].items():
        paces = [e["path_length"] / e["steps"] for e in episodes if e["success"]]
        assert report["aggregate"][name]["mean_pace"] == (pytest.approx(np.mean(paces)) if paces else None)
    path = tmp_path / "report.json"
    write_report(path, typed_report)
    assert plain(read_report(path)) == json.loads(path.read_text())
    assert read_report(path) == typed_report
    assert "NaN" not in path.read_text()


def test_every_policy_drives_the_worlds_the_report_lists(report):
    config = preset("small")
    env = NavEnv(config)
    try:
        for entry in report["worlds"][:3]:
            assert entry["seed"] == episode_seed(2, entry["episode"])
            env.reset(seed=entry["seed"])
            assert World.from_dict(entry["world"]).to_dict() == env.world.to_dict()
            assert seeded_world(config.world, entry["seed"]).to_dict() == env.world.to_dict()
    finally:
        env.close()
    for episodes in report["per_episode"].values():
        for e in episodes:
            start = report["worlds"][e["episode"]]["world"]["start"]
            assert e["path"][0] == pytest.approx(start, abs=1e-4)


def test_rounds_continue_past_the_evaluation_episodes_until_the_budget(agent):
    [scripted] = evaluate(preset("small"), ["scripted"], 1, 2, step_budget=300)
    assert len(scripted.evaluated) == 1
    assert scripted.steps_run >= 300 and len(scripted.results) > 1
    assert sum(r.steps for r in scripted.results[:scripted.rounds.rounds]) == scripted.rounds.steps


def test_two_workers_give_the_same_report_as_one(agent):
    specs = ["random", str(agent)]
    one = evaluate(preset("small"), specs, 3, 4, step_budget=100, workers=1)
    two = evaluate(preset("small"), specs, 3, 4, step_budget=100, workers=2)
    for a, b in zip(one, two):
        assert [r.to_dict() for r in a.results] == [r.to_dict() for r in b.results]
        assert a.rounds == b.rounds


def test_an_epsilon_greedy_evaluation_is_reproducible_and_leaves_built_in_policies_alone(agent):
    specs = ["scripted", str(agent)]
    greedy = evaluate(preset("small"), specs, 4, 5, workers=1)
    one = evaluate(preset("small"), specs, 4, 5, workers=1, epsilon=0.5)
    two = evaluate(preset("small"), specs, 4, 5, workers=2, epsilon=0.5)
    assert [[r.to_dict() for r in e.results] for e in one] == [[r.to_dict() for r in e.results] for e in two]
    assert [r.to_dict() for r in one[0].results] == [r.to_dict() for r in greedy[0].results]  # scripted as it is
    assert [r.path.tolist() for r in one[1].results] != [r.path.tolist() for r in greedy[1].results]
    assert one[1].description["epsilon"] == 0.5 and greedy[1].description["epsilon"] == 0.0


def test_a_timeout_standing_still_or_turning_in_place_is_a_loop():
    still = np.zeros((LOOP_STEPS + 5, 3))
    turning = still.copy()
    turning[:, 2] = np.linspace(0, 3, len(turning))
    driving = turning.copy()
    driving[:, 0] = np.linspace(0, 1, len(driving))
    same = [4] * (LOOP_STEPS + 4)
    assert is_loop("timeout", same, still) and is_loop("timeout", same, turning)
    assert not is_loop("timeout", same, driving)  # moving on: not a loop
    assert not is_loop("timeout", [*same[:-1], 3], still)  # another action at the end
    assert not is_loop("collision", same, still)
    assert not is_loop("timeout", same[:LOOP_STEPS - 1], still[:LOOP_STEPS])  # too short to tell


def test_eval_cli_prints_the_comparison_and_writes_report_and_plot(tmp_path):
    out, plot = tmp_path / "r.json", tmp_path / "paths.png"
    result = run("eval", "random", "scripted", "--preset", "small", "--episodes", "6", "--seed", "1",
                 "--step-budget", "200", "--out", str(out), "--plot", str(plot))
    assert result.exit_code == 0, result.output
    assert "scripted vs random (paired by world; 95% bootstrap CI):" in result.stdout
    assert "success rate" in result.stdout and "rounds" in result.stdout
    report = read_report(out)
    assert report.aggregate["scripted"].rounds.step_budget == 200
    image = cv2.imread(str(plot))
    assert image is not None and image.shape[0] > 400 and image.shape[1] > 400
    colours = {tuple(int(v) for v in c[::-1]) for c in image.reshape(-1, 3)}  # BGR → RGB
    assert RUN_COLOURS[0] in colours and RUN_COLOURS[1] in colours  # both policies' paths, in the viewer's colours
    first = plot.read_bytes()
    run("eval", "random", "scripted", "--preset", "small", "--episodes", "6", "--seed", "1", "--plot", str(plot))
    assert plot.read_bytes() == first


def test_the_path_plot_comes_as_vector_graphics_for_papers(tmp_path):
    for suffix, start in ((".svg", b"<?xml"), (".pdf", b"%PDF")):
        plot = tmp_path / f"paths{suffix}"
        assert run("eval", "scripted", "--preset", "small", "--episodes", "2", "--plot", str(plot)).exit_code == 0
        data = plot.read_bytes()
        assert data.startswith(start)
        run("eval", "scripted", "--preset", "small", "--episodes", "2", "--plot", str(plot))
        assert plot.read_bytes() == data  # no dates, no random ids
    assert b"x (m)" in (tmp_path / "paths.svg").read_bytes() and b"scripted" in (tmp_path / "paths.svg").read_bytes()
    result = run("eval", "scripted", "--preset", "paper", "--episodes", "100", "--plot", str(tmp_path / "paths.jpg"))
    assert result.exit_code == 2 and ".png, .svg or .pdf" in result.output


def test_eval_record_writes_valid_datasets_with_the_agents_quantiles(agent, tmp_path):
    result = run("eval", "scripted", str(agent), "--preset", "small", "--episodes", "2", "--record",
                 str(tmp_path / "rec"))
    assert result.exit_code == 0, result.output
    scripted, trained = tmp_path / "rec" / "scripted", tmp_path / "rec" / agent.name
    for root in (scripted, trained):
        assert inspect_dataset(root).ok, inspect_dataset(root).problems
    files = sorted((trained / "data").glob("*.mcap"))
    log = read_episode(files[0])
    assert log.quantiles is not None
    steps = read_rows(trained)[0]["steps"]
    assert log.quantiles.values.shape == (steps, 11, train_preset("fast").agent.quantiles)
    assert np.array_equal(log.quantiles.values.mean(-1).argmax(-1), log.quantiles.chosen)
    assert read_episode(sorted((scripted / "data").glob("*.mcap"))[0]).quantiles is None
    assert verify_episode(read_episode(files[0], VERIFIED_TOPICS)) is None
    again = run("eval", "scripted", "--preset", "small", "--episodes", "1", "--record", str(tmp_path / "rec"))
    assert again.exit_code == 2 and "exists and is not empty" in again.output and "--overwrite" in again.output


def test_without_a_task_option_a_checkpoint_is_evaluated_on_its_own_task(agent, tmp_path):
    result = run("eval", str(agent), "random", "--episodes", "1", "--out", str(tmp_path / "r.json"))
    assert result.exit_code == 0, result.output
    assert f"task: the one {agent} was trained on" in result.stdout
    assert read_report(tmp_path / "r.json").config == train_preset("fast").sim.to_dict()
    assert "task:" not in run("eval", "random", "--episodes", "1").stdout  # built-ins only: the paper's


@pytest.mark.parametrize("args, message", [
    (["eval", "random", "random", "--preset", "small"], "once"),
    (["eval", "nonexistent-policy", "--preset", "small"], "unknown policy"),
])
def test_bad_policies_are_one_line_errors(args, message):
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output


def test_a_damaged_checkpoint_and_a_foreign_report_are_refused(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    result = CliRunner().invoke(cli, ["eval", str(bad), "--preset", "small", "--episodes", "1"])
    assert result.exit_code == 2 and "not a loadable checkpoint" in result.output
    other = tmp_path / "other.json"
    other.write_text('{"format": "something else"}')
    with pytest.raises(ReportError, match="not a qrkit eval report"):
        read_report(other)


def test_reports_written_before_the_typed_schema_still_load():
    """Every committed report (some from before the evaluation's ε and the loop count existed) reads into an
    EvalReport, and writes back as the same JSON, plus only the fields that were added since, at their defaults
    (the pace: taken from its episodes)."""
    root = Path(__file__).resolve().parents[1] / "results"
    older = root / "fast-comparison" / "cells" / "d3qn-seed0" / "eval.json"
    data = json.loads(older.read_text())
    assert "epsilon" not in data and "loop_rate" not in data["aggregate"]["d3qn"]  # the case this test keeps
    report = read_report(older)
    assert report.epsilon == 0.0 and report.aggregate["d3qn"].loop_rate is None
    assert report.per_episode["d3qn"][0].loop is None
    written = plain(report)
    assert written.pop("epsilon") == 0.0
    assert all(a.pop("loop_rate") is None for a in written["aggregate"].values())
    assert all(e.pop("loop") is None for episodes in written["per_episode"].values() for e in episodes)
    successes = [e for e in data["per_episode"]["d3qn"] if e["success"]]
    assert written["aggregate"]["d3qn"].pop("mean_pace") == pytest.approx(
        np.mean([e["path_length"] / e["steps"] for e in successes]))
    assert json.loads(json.dumps(written)) == data
    reports = sorted(root.rglob("*.json"))
    assert sum(1 for path in reports if '"qrkit-eval-report"' in path.read_text()[:50000] and read_report(path)) >= 50


@pytest.mark.parametrize("damage, message", [
    (lambda d: d["aggregate"]["d3qn"].update(success_rate="high"), "aggregate.d3qn.success_rate: expected a finite"),
    (lambda d: d["aggregate"]["d3qn"].update(spl=1.5), "aggregate.d3qn: spl 1.5 is outside [0, 1]"),
    (lambda d: d["per_episode"]["d3qn"].pop(), "per_episode.d3qn: 199 episodes"),
    (lambda d: d["per_episode"]["d3qn"][3].pop("steps"), "per_episode.d3qn[3].steps: missing"),
    (lambda d: d["per_episode"]["d3qn"][3].update(steps=-5), "per_episode.d3qn[3]: a negative step count"),
    (lambda d: d["per_episode"]["d3qn"][3].update(path_length=-1.0), "per_episode.d3qn[3]: a negative step count"),
    (lambda d: d.update(comparison=[{"baseline": "a"}]), "comparison[0].policy: missing"),
    (lambda d: d.update(step_budget=None), "aggregate.d3qn.rounds: given without a step budget"),
])
def test_a_report_that_is_not_what_its_format_says_is_one_line(tmp_path, damage, message):
    data = json.loads((Path(__file__).resolve().parents[1] / "results" / "fast-comparison" / "cells" / "d3qn-seed0"
                       / "eval.json").read_text())
    damage(data)
    path = tmp_path / "report.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ReportError, match="not an eval report qrkit reads") as error:
        read_report(path)
    assert message in str(error.value) and "\n" not in str(error.value)


@pytest.mark.parametrize("script, reports, committed", [
    ("timeouts.py", ["paper/eval-seed0-step435000.json"], "paper/timeouts-seed0-step435000.txt"),
    ("steps.py", ["paper-camera/eval-seed0-step375000-eps0.05.json", "paper-camera/eval-seed0-step435000-eps0.05.json"],
     "paper-camera/steps-seed0.txt")])
def test_the_committed_report_scripts_print_what_is_committed(script, reports, committed):
    root = Path(__file__).parents[1]
    command = [sys.executable, f"results/{script}", *(f"results/{report}" for report in reports)]
    result = subprocess.run(command, capture_output=True, text=True, cwd=root)
    assert result.returncode == 0, result.stderr
    assert result.stdout == (root / "results" / committed).read_text()

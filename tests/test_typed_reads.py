"""The typed readers against a stranger's files (issue 26's schema, attacked by a red-team pass): eval reports,
sweep specs, stored spec.json, cells' reports and curves. Each bad file is one line, exit 2, fast."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest

from test_untrusted_reads import COMPARISON, invoke, one_line  # fast-comparison: no loop counts, budget 6000

CELL = Path("cells") / "d3qn-seed0" / "eval.json"


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


def tree(levels: int) -> list:
    return [1, 2, 3, 4] if levels == 0 else [tree(levels - 1) for _ in range(4)]


@pytest.fixture
def sweep(tmp_path) -> Path:
    root = tmp_path / "sweep"
    shutil.copytree(COMPARISON, root)
    return root


def edited(path: Path, edit) -> Path:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    return path


def cell(data: dict) -> dict:
    return data["aggregate"]["d3qn"]


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["policies"][0].pop("name"), "policies[0].name: missing"),
    (lambda d: cell(d).update(mean_path_length=-5.0), "mean_path_length -5 is negative"),
    (lambda d: cell(d).update(episodes=5), "successes of 5 episodes"),
    (lambda d: cell(d).update(successes=cell(d)["successes"] - 1), "is not"),
    (lambda d: cell(d)["rounds"].update(rounds=-50), "rounds.rounds -50 is negative"),
    (lambda d: cell(d)["rounds"].update(steps=10**9), "not within a step budget of 6000"),
    (lambda d: cell(d)["rounds"].update(goals=10**6), "are not"),
    (lambda d: cell(d)["rounds"].update(step_budget=7), "not within a step budget of 7"),
    (lambda d: d.update(step_budget=0), "step_budget 0: must be at least 1"),
    (lambda d: d.update(epsilon=2), "epsilon 2 is not a probability"),
    (lambda d: d["aggregate"].update({"gh\nost": 5}), "aggregate.'gh\\nost': expected a mapping"),
    (lambda d: d.update(seed=json.loads(nested(900))), "seed: expected an integer, got a list of 1 values"),
])
def test_a_tampered_cell_report_is_one_line_naming_the_field(sweep, edit, message):
    edited(sweep / CELL, edit)
    one_line(invoke("sweep", "report", str(sweep)), "not an eval report qrkit reads", message)


def test_a_value_that_is_a_huge_tree_is_refused_at_once_in_a_short_line(sweep, tmp_path):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"task": {"preset": "fast"}, "algorithms": ["d3qn"], "seeds": [0], "steps": tree(8)}))
    started = time.perf_counter()
    result = invoke("sweep", "run", str(spec), "--out", str(tmp_path / "out"))
    one_line(result, "steps: expected a number or null, got a list of 4 values")
    assert time.perf_counter() - started < 5 and len(result.output) < 300


@pytest.mark.parametrize("text, message", [
    ("? [a]\n: 1\n", "a mapping key that is a list (line 1)"),
    ("task: {preset: fast}\nalgorithms: [d3qn, d3qn]\nseeds: [0]\n", "algorithms: each algorithm may be given once"),
    ("task: {preset: fast}\nalgorithms: [d3qn]\nseeds: [1, -3]\n", "seeds[1]: must be in"),
    ("task: {preset: fast}\nalgorithms: [d3qn]\nseeds: [0]\ncurve: {episodes: 5, every: 1000000000000}\n",
     "curve.every: checkpoint_every"),
    ('{"task": {"preset": "fast"}, "algorithms": ["d3qn"], "seeds": ' + nested(600) + "}",
     "seeds[0]: expected an integer"),
])
def test_a_bad_spec_file_is_one_line(tmp_path, text, message):
    spec = tmp_path / ("spec.json" if text.startswith("{") else "spec.yaml")
    spec.write_text(text)
    one_line(invoke("sweep", "run", str(spec), "--out", str(tmp_path / "out")), message)
    assert not (tmp_path / "out").exists()


def test_a_stored_spec_whose_algorithms_run_different_tasks_is_refused(sweep):
    edited(sweep / "spec.json", lambda d: d["algorithms"]["qr-d3qn"]["sim"]["episode"].update(max_steps=7))
    one_line(invoke("sweep", "report", str(sweep)), "algorithms.qr-d3qn: changes the task (sim)")


def test_a_curve_whose_steps_repeat_is_refused(sweep):
    path = sweep / "cells" / "d3qn-seed0" / "curve.json"
    edited(path, lambda d: d["points"].append(dict(d["points"][0])))
    one_line(invoke("sweep", "report", str(sweep)), "steps are not positive and increasing")


def test_a_ratio_that_overflows_has_no_value_and_the_json_stays_valid(sweep):
    def tiny(data: dict) -> None:
        for episode in data["per_episode"]["d3qn"]:
            episode["path_length"] = 5e-324

    edited(sweep / CELL, tiny)
    result = invoke("sweep", "report", str(sweep), "--json")
    assert result.exit_code == 0, result.output
    paired = json.loads(result.output)["comparisons"][0]["metrics"]["route_length"]["per_seed"]
    assert paired["0"] is None
    assert "inf" not in invoke("sweep", "report", str(sweep)).output


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("report") / "report.json"
    assert invoke("eval", "scripted", "--preset", "small", "--episodes", "2", "--out", str(path)).exit_code == 0
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda row: row.update(path=[[None, 1, 2]] + row["path"][1:]), "path: poses are not (x, y, yaw) of three finite"),
    (lambda row: row.update(path=[["1", "2", "3"]] + row["path"][1:]), "poses are not (x, y, yaw)"),
    (lambda row: row.update(path=[[True, False, True]] + row["path"][1:]), "poses are not (x, y, yaw)"),
    (lambda row: row.update(path=[[1, 2]] + row["path"][1:]), "poses are not (x, y, yaw)"),
    (lambda row: row.update(steps=row["steps"] - 1), "per_episode.scripted[0].path: "),
])
def test_view_of_a_report_with_a_path_that_is_not_poses_is_one_line(report, tmp_path, edit, message):
    path = tmp_path / "report.json"
    shutil.copy(report, path)
    edited(path, lambda d: edit(d["per_episode"]["scripted"][0]))
    one_line(invoke("view", str(path), "--save", str(tmp_path / "v.rrd")), message)
    assert not (tmp_path / "v.rrd").exists()

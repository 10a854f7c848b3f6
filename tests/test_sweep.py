"""`qrkit sweep`: bad specs are one line, and the outputs do not depend on backend, workers or kills."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from killing import kill_when, wait_unlocked
from qrkit.sweep.report import sweep_report
from qrkit.sweep.runner import SweepError, read_spec, run_sweep
from qrkit.sweep.spec import load_spec, spec_changes
from qrkit.typed import plain
from qrkit_cli.main import cli

QRKIT = Path(sys.executable).parent / "qrkit"
TINY = {
    "task": {"preset": "fast", "overrides": {"agent": {"learning_starts": 50}}},
    "steps": 200,
    "algorithms": ["d3qn", "qr-d3qn"],
    "seeds": [0, 1],
    "curve": {"every": 100, "episodes": 2},
    "eval": {"episodes": 3, "seed": 1000, "step_budget": 150, "baselines": ["scripted"]},
}


def _spec_file(folder: Path, **changes) -> Path:
    path = folder / "spec.yaml"
    path.write_text(yaml.safe_dump({**TINY, **changes}))
    return path


def _outputs(root: Path) -> dict:
    """What a sweep produced: its report, and every cell's evaluated episodes and curve."""
    cells = {}
    for cell in sorted((root / "cells").iterdir()):
        report = json.loads((cell / "eval.json").read_text())
        curve = cell / "curve.json"
        cells[cell.name] = (report["per_episode"], report["aggregate"],
                            json.loads(curve.read_text()) if curve.exists() else None)
    return {"report": plain(sweep_report(root)), "cells": cells}


def _one_line_error(result, message: str) -> None:
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    last = result.output.strip().splitlines()[-1]
    assert last.startswith("Error: ") and message in last, result.output


@pytest.fixture(scope="module")
def uninterrupted_root(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("sweep")
    run_sweep(load_spec(_spec_file(folder)), folder / "out")  # one worker, in this process
    return folder / "out"


@pytest.fixture(scope="module")
def uninterrupted(uninterrupted_root) -> dict:
    return _outputs(uninterrupted_root)


def test_the_report_compares_every_metric(uninterrupted):
    report = uninterrupted["report"]
    assert report["finished"] == {"d3qn": [0, 1], "qr-d3qn": [0, 1]}
    [comparison] = report["comparisons"]
    assert comparison["algorithm"] == "qr-d3qn" and comparison["baseline"] == "d3qn"
    assert set(comparison["metrics"]) == {"success_rate", "route_length", "avoidance_path", "pace", "spl", "rounds"}
    assert [point["step"] for point in report["curves"]["d3qn"]] == [100, 200]
    assert report["baselines"]["scripted"]["success_rate"] == pytest.approx(
        uninterrupted["cells"]["baselines"][1]["scripted"]["success_rate"])


def test_two_workers_give_the_same_outputs(uninterrupted, tmp_path):
    root = tmp_path / "out"
    result = CliRunner().invoke(cli, ["sweep", "run", str(_spec_file(tmp_path)), "--out", str(root),
                                      "--workers", "2"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert _outputs(root) == uninterrupted


def test_a_ray_backend_gives_the_same_outputs(uninterrupted, tmp_path):
    pytest.importorskip("ray")
    root = tmp_path / "out"
    result = CliRunner().invoke(cli, ["sweep", "run", str(_spec_file(tmp_path)), "--out", str(root),
                                      "--backend", "ray", "--workers", "2"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert _outputs(root) == uninterrupted


def test_a_cell_with_more_threads_than_the_ray_cluster_has_cpus_is_refused_not_left_waiting(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, logging_level="error")
    try:
        with pytest.raises(SweepError, match="trains on 2 torch threads, and the Ray cluster has 1 CPUs"):
            run_sweep(load_spec(_spec_file(tmp_path, seeds=[0], threads=2)), tmp_path / "out", backend="ray")
    finally:
        ray.shutdown()


def test_a_killed_sweep_reruns_to_the_same_outputs(uninterrupted, tmp_path):
    spec, root = _spec_file(tmp_path), tmp_path / "out"
    command = [str(QRKIT), "sweep", "run", str(spec), "--out", str(root), "--workers", "2"]
    # kill as soon as a cell has its first checkpoint: mid-training or mid-curve
    kill_when(command, lambda: bool(list(root.glob("cells/*/run/last"))), what="sweep")
    assert not (root / "cells" / "d3qn-seed1" / "eval.json").exists(), "killed too late to test anything"
    wait_unlocked(root)
    rerun = subprocess.run(command, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    assert _outputs(root) == uninterrupted


def test_another_sweeps_finished_cells_of_the_same_config_are_copied_not_trained(uninterrupted_root, tmp_path):
    algorithms = {"qr-d3qn": {"agent": {"algo": "qr-d3qn"}},
                  "qr-lr": {"agent": {"algo": "qr-d3qn", "learning_rate": 2e-3}}}
    ladder = _spec_file(tmp_path, seeds=[0], algorithms=algorithms)
    root = tmp_path / "ladder"
    result = CliRunner().invoke(cli, ["sweep", "run", str(ladder), "--out", str(root), "--reuse",
                                      str(uninterrupted_root)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "1 cells run, all 3 finished" in result.output  # qr-lr trained; qr-d3qn seed 0 and the baselines copied
    for name in ("qr-d3qn-seed0", "baselines"):
        here, there = root / "cells" / name, uninterrupted_root / "cells" / name
        assert sorted(p.name for p in here.iterdir()) == sorted(p.name for p in there.iterdir() if p.name != "run")
        for file in ("eval.json", "curve.json"):
            assert (here / file).exists() == (there / file).exists()
            assert not (here / file).exists() or (here / file).read_bytes() == (there / file).read_bytes()
        assert "reused from" in (here / "cell.log").read_text().splitlines()[-1]
    assert (root / "cells" / "qr-lr-seed0" / "run").is_dir()
    assert sweep_report(root).finished == {"qr-d3qn": [0], "qr-lr": [0]}
    # another evaluation is another cell: nothing is copied
    other = _spec_file(tmp_path, seeds=[0], eval={**TINY["eval"], "episodes": 2})
    result = CliRunner().invoke(cli, ["sweep", "run", str(other), "--out", str(tmp_path / "other"), "--reuse",
                                      str(uninterrupted_root)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "3 cells run" in result.output


def test_a_cell_trains_on_the_threads_its_spec_gives_it_and_resumes_only_on_them(uninterrupted_root, tmp_path,
                                                                                 monkeypatch):
    spec = _spec_file(tmp_path, seeds=[0], threads={"default": 1, "qr-d3qn-seed0": 2})
    root = tmp_path / "out"
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0})
    result = CliRunner().invoke(cli, ["sweep", "run", str(spec), "--out", str(root), "--reuse",
                                      str(uninterrupted_root)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "more than the 1 cores" in result.output
    # d3qn seed 0 and the baselines are the other sweep's cells; qr-d3qn seed 0 on two threads is not
    assert "1 cells run, all 3 finished" in result.output
    assert "torch threads a training cell: 2 (1 cell)" in (root / "sweep.log").read_text()
    cell = root / "cells" / "qr-d3qn-seed0"
    assert json.loads((cell / "run" / "config.json").read_text())["machine"]["kernels"]["torch_threads"] == 2
    assert "on 2 torch threads" in (cell / "cell.log").read_text().splitlines()[0]
    report = CliRunner().invoke(cli, ["sweep", "report", str(root)], catch_exceptions=False).output
    assert report.splitlines()[2] == "trained on 2 torch threads: qr-d3qn-seed0"
    # the same cell on one thread would be another run: finished, it keeps its threads; started, it resumes on
    # them only; a cell not started yet may take others, and a seed added later too
    one = _spec_file(tmp_path, seeds=[0])
    _one_line_error(CliRunner().invoke(cli, ["sweep", "run", str(one), "--out", str(root)]),
                    "cell qr-d3qn-seed0 finished on 2 torch threads, and the spec gives it 1")
    (cell / "eval.json").unlink()
    _one_line_error(CliRunner().invoke(cli, ["sweep", "run", str(one), "--out", str(root)]),
                    "started on 2 torch threads")
    more = _spec_file(tmp_path, seeds=[0, 1], threads={"default": 2, "d3qn-seed0": 1, "d3qn-seed1": 1})
    result = CliRunner().invoke(cli, ["sweep", "run", str(more), "--out", str(root)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "3 cells run" in result.output  # qr-d3qn-seed0 resumed, both seed-1 cells trained
    assert json.loads((root / "cells" / "qr-d3qn-seed1" / "run" / "config.json").read_text())[
        "machine"]["kernels"]["torch_threads"] == 2


def _edit_json(path: Path, change) -> None:
    path.write_text(json.dumps(change(json.loads(path.read_text()))))


def _replace_by_link(path: Path, target: Path) -> None:
    path.unlink()
    path.symlink_to(target)


def test_a_reuse_folder_that_is_no_sweep_or_a_loop_is_one_line_and_leaves_nothing(tmp_path):
    spec, root = _spec_file(tmp_path, seeds=[0]), tmp_path / "out"
    (tmp_path / "empty").mkdir()
    (tmp_path / "loop1").symlink_to("loop2")
    (tmp_path / "loop2").symlink_to("loop1")
    for source, message in ((tmp_path / "empty", "holds no sweep"), (root, "is the sweep folder itself"),
                            (tmp_path / "loop1", "a loop of links")):
        result = CliRunner().invoke(cli, ["sweep", "run", str(spec), "--out", str(root), "--reuse", str(source)])
        _one_line_error(result, message)
        assert not root.exists()


@pytest.mark.parametrize("damage, message", [
    (lambda cell: _edit_json(cell / "eval.json", lambda d: {**d, "epsilon": 0.5}), "another evaluation's report"),
    (lambda cell: shutil.copy(cell.parent / "qr-d3qn-seed0" / "eval.json", cell / "eval.json"), "no policy 'd3qn'"),
    (lambda cell: (cell / "curve.json").unlink(), "curve.json"),
    (lambda cell: _edit_json(cell / "curve.json", lambda d: {**d, "cell": "qr-d3qn-seed0"}),
     "not this sweep's learning curve of d3qn-seed0"),
    (lambda cell: _replace_by_link(cell / "cell.log", Path("/etc/passwd")), "outside"),
], ids=["epsilon", "policy", "no-curve", "curve-of-another-cell", "log-outside"])
def test_a_damaged_cell_to_reuse_is_one_line_naming_it(uninterrupted_root, tmp_path, damage, message):
    damaged = tmp_path / "damaged"
    shutil.copytree(uninterrupted_root, damaged)
    damage(damaged / "cells" / "d3qn-seed0")
    spec, root = _spec_file(tmp_path, seeds=[0]), tmp_path / "out"
    result = CliRunner().invoke(cli, ["sweep", "run", str(spec), "--out", str(root), "--reuse", str(damaged)])
    _one_line_error(result, f"--reuse {damaged}: cell d3qn-seed0: ")
    assert message in result.output
    assert not (root / "cells" / "d3qn-seed0").exists()


def test_a_sweep_does_not_write_its_cells_through_a_link(uninterrupted_root, tmp_path):
    root, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    elsewhere.mkdir()
    root.mkdir()
    shutil.copy(uninterrupted_root / "spec.json", root / "spec.json")
    (root / "cells").symlink_to(elsewhere)
    result = CliRunner().invoke(cli, ["sweep", "run", str(_spec_file(tmp_path)), "--out", str(root), "--reuse",
                                      str(uninterrupted_root)])
    _one_line_error(result, "a link or not a folder")
    assert not any(elsewhere.iterdir())


def test_a_committed_sweep_reports_without_its_checkpoints(uninterrupted_root, uninterrupted, tmp_path):
    root = tmp_path / "out"
    shutil.copytree(uninterrupted_root, root)
    for run in root.glob("cells/*/run"):
        shutil.rmtree(run / "checkpoints")
        (run / "last").unlink()
    assert plain(sweep_report(root)) == uninterrupted["report"]


def test_a_changed_spec_is_refused_naming_the_field_and_more_seeds_extend_it(tmp_path):
    spec, root = _spec_file(tmp_path, seeds=[0], curve=None, eval={"episodes": 2, "seed": 1000}), tmp_path / "out"
    assert CliRunner().invoke(cli, ["sweep", "run", str(spec), "--out", str(root)]).exit_code == 0
    changed = _spec_file(tmp_path, seeds=[0], curve=None, eval={"episodes": 3, "seed": 1000})
    _one_line_error(CliRunner().invoke(cli, ["sweep", "run", str(changed), "--out", str(root)]), "eval.episodes")
    more = _spec_file(tmp_path, seeds=[0, 1], curve=None, eval={"episodes": 2, "seed": 1000})
    result = CliRunner().invoke(cli, ["sweep", "run", str(more), "--out", str(root)])
    assert result.exit_code == 0, result.output
    assert "2 cells run" in result.output
    assert sweep_report(root).finished == {"d3qn": [0, 1], "qr-d3qn": [0, 1]}


@pytest.mark.parametrize("change, message", [
    ({"algorithms": ["d3qn", "iqn"]}, "unknown algorithm 'iqn'"),
    ({"seeds": []}, "seeds: expected a non-empty list"),
    ({"task": {"preset": "tiny"}}, "task.preset: unknown preset 'tiny'"),
    ({"task": {}}, "task: give exactly one of preset or config"),
    ({"algorithms": {"qr-d3qn": {"agent": {"learning_rate": -1}}}}, "algorithms.qr-d3qn.agent.learning_rate"),
    ({"eval": {"episodes": 0}}, "eval.episodes: must be in"),
    ({"evaluation": {}}, "evaluation: unknown key"),
    ({"threads": 0}, "threads: must be in"),
    ({"threads": {"qr-d3qn-seed0": 2}}, "threads: a mapping gives a default"),
    ({"threads": {"default": 2, "qr-d3qn-seed7": 1}}, "threads.qr-d3qn-seed7: names no training cell"),
    ({"threads": {"default": 2, "baselines": 1}}, "threads.baselines: names no training cell"),
    ({"threads": {"default": 2, "bogus": 2}}, "threads.bogus: names no training cell"),
    ({"threads": {"default": 2, "a\nb": 1}}, "threads.'a\\nb': names no training cell"),
])
def test_a_bad_spec_is_one_line_and_exit_2(tmp_path, change, message):
    result = CliRunner().invoke(cli, ["sweep", "run", str(_spec_file(tmp_path, **change)), "--out",
                                      str(tmp_path / "out")])
    _one_line_error(result, message)
    assert len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_a_folder_that_holds_something_else_is_refused(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "notes.txt").write_text("mine")
    result = CliRunner().invoke(cli, ["sweep", "run", str(_spec_file(tmp_path)), "--out", str(tmp_path / "out")])
    _one_line_error(result, "holds no sweep")
    assert (tmp_path / "out" / "notes.txt").read_text() == "mine"


def test_the_report_command_prints_tables_json_and_curves(uninterrupted_root, uninterrupted, tmp_path):
    plot = tmp_path / "curves.png"
    result = CliRunner().invoke(cli, ["sweep", "report", str(uninterrupted_root), "--plot", str(plot)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "qr-d3qn vs d3qn" in result.output and "P(improvement)" in result.output
    assert plot.read_bytes().startswith(b"\x89PNG")
    again = tmp_path / "again.png"
    CliRunner().invoke(cli, ["sweep", "report", str(uninterrupted_root), "--plot", str(again)])
    assert again.read_bytes() == plot.read_bytes()
    result = CliRunner().invoke(cli, ["sweep", "report", str(uninterrupted_root), "--json"], catch_exceptions=False)
    assert json.loads(result.output) == json.loads(json.dumps(uninterrupted["report"]))


def test_a_damaged_cell_report_is_one_line(uninterrupted_root, tmp_path):
    root = tmp_path / "out"
    shutil.copytree(uninterrupted_root, root, ignore=shutil.ignore_patterns("checkpoints"))
    (root / "cells" / "qr-d3qn-seed1" / "eval.json").write_text('{"format": "qrkit-eval-report"')
    _one_line_error(CliRunner().invoke(cli, ["sweep", "report", str(root)]), "not a readable eval report")


@pytest.mark.parametrize("file, damage, message", [
    ("spec.json", lambda d: {**d, "seeds": "all"}, "a damaged sweep spec"),
    ("cells/d3qn-seed0/eval.json", lambda d: {**d, "seed": 7}, "another evaluation's report"),
    ("cells/d3qn-seed0/eval.json", lambda d: {**d, "aggregate": {"d3qn": {"success_rate": "high"}}},
     "not an eval report qrkit reads"),
    ("cells/d3qn-seed0/curve.json", lambda d: {**d, "points": [{"step": 100, "success_rate": None}]},
     "a learning curve without a list of points"),
    ("spec.json", lambda d: {**d, "cell_threads": {"d3qn-seed0": 1}}, "the default's threads, given as a cell's"),
])
def test_a_damaged_sweep_file_is_one_line(uninterrupted_root, tmp_path, file, damage, message):
    root = tmp_path / "out"
    shutil.copytree(uninterrupted_root, root, ignore=shutil.ignore_patterns("checkpoints"))
    path = root / file
    path.write_text(json.dumps(damage(json.loads(path.read_text()))))
    _one_line_error(CliRunner().invoke(cli, ["sweep", "report", str(root)]), message)


@pytest.mark.parametrize("name, on_the_page", [("fast-comparison", True), ("paper-lidar-comparison", True),
                                               ("camera-ladder-small", True), ("camera-ladder-small-adam", False),
                                               ("paper-camera-comparison", False)])
def test_the_committed_sweeps_regenerate_their_reports(name, on_the_page):
    """Each committed sweep folder's report.txt, and where the results page quotes it whole, the page's table."""
    root = Path(__file__).resolve().parent.parent / "results" / name
    result = CliRunner().invoke(cli, ["sweep", "report", str(root)], catch_exceptions=False)
    assert result.output == (root / "report.txt").read_text()
    if on_the_page:
        assert result.output.strip() in (root.parent.parent / "docs" / "results.md").read_text()


@pytest.mark.parametrize("name", ["fast-comparison", "paper-lidar-comparison", "camera-ladder-small",
                                  "camera-ladder-small-adam", "paper-camera-comparison"])
def test_the_committed_sweeps_are_what_their_specs_resolve_to_today(name):
    """A preset or default that moves under a committed sweep would make its rerun refuse the folder: the spec
    it was run from (its own spec.yaml, else the example's) resolves to the configs its cells trained with."""
    top = Path(__file__).resolve().parent.parent
    root = top / "results" / name
    source = root / "spec.yaml" if (root / "spec.yaml").exists() else top / "examples" / "sweeps" / f"{name}.yaml"
    assert spec_changes(read_spec(root), load_spec(source)) == []


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[1] / "examples" / "sweeps").glob("*.yaml")),
                         ids=lambda path: path.name)
def test_every_example_spec_resolves(path):
    assert load_spec(path).algorithms

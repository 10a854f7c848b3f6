"""What qrkit reads back from a stranger's folder (issue 25's second round): numbers out of range, tampered
checkpoints, links leading out of sweep and run folders, work and memory beyond the machine, a full disk.
Each ends in one line (exit 2), a completed output, or resuming's fallback to an older checkpoint."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from qrkit.agents.checkpoint import last_checkpoint
from qrkit.config import dump_config
from qrkit.numbers import MAX_FLOAT, MAX_INT, loads
from qrkit.train.config import train_preset
from qrkit_cli.main import cli

ROOT = Path(__file__).resolve().parents[1]
COMPARISON = ROOT / "results" / "fast-comparison"  # a committed sweep folder: spec, cells' reports and curves
BIG = "1" + "0" * 400


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args))


def one_line(result, *fragments: str) -> None:
    assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
    assert all(fragment in result.output for fragment in fragments), result.output


# -- the numeric reader --------------------------------------------------------------------------------


@pytest.mark.parametrize("text, message", [
    ('{"a": {"b": [1, ' + BIG + ']}}', "a.b[1]: an integer of 1329 bits, beyond"),
    ('{"x": 1.7e308}', f"x: 1.7e+308, beyond ±{MAX_FLOAT:g}"),
    ('{"x": 1e400}', "x: inf, not a finite number"),
    ('[NaN]', "[0]: nan, not a finite number"),
    ('{"k": 1, "k": 2}', "the key 'k' is given twice in one object"),
])
def test_loads_refuses_a_number_no_file_of_ours_holds_naming_its_field(text, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("+", r"\+")):
        loads(text)


def test_loads_keeps_what_qrkit_writes_and_any_float_for_measurements():
    ours = {"seed": MAX_INT, "rate": -1e15, "none": None}
    assert loads(json.dumps(ours)) == ours
    assert loads('{"loss": NaN, "q": 1e300}', any_float=True)["q"] == 1e300  # a diverged run's rows
    with pytest.raises(ValueError, match="bits"):
        loads('{"step": ' + BIG + "}", any_float=True)


def test_every_committed_json_result_reads_back():
    for path in sorted((ROOT / "results").rglob("*.json")):
        loads(path.read_bytes())


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("report") / "report.json"
    result = invoke("eval", "scripted", "--preset", "small", "--episodes", "2", "--out", str(path))
    assert result.exit_code == 0, result.output
    return path


def tampered(report: Path, tmp_path: Path, edit) -> Path:
    data = json.loads(report.read_text())
    edit(data["per_episode"]["scripted"][0])
    path = tmp_path / "report.json"
    path.write_text(json.dumps(data).replace('"BIG"', BIG))
    return path


def test_view_of_a_report_whose_world_holds_more_cubes_than_any_task_is_one_line(report, tmp_path):
    data = json.loads(report.read_text())
    data["worlds"][0]["world"]["obstacles"] = [[0.0, 0.0]] * 20000
    (tmp_path / "cubes.json").write_text(json.dumps(data))
    one_line(invoke("view", str(tmp_path / "cubes.json"), "--save", str(tmp_path / "v.rrd")),
             "the world has 20000 obstacles, more than any task's 10000")


@pytest.mark.parametrize("edit, message", [
    (lambda row: row.update(path_length="BIG"), "per_episode.scripted[0].path_length: an integer of"),
    (lambda row: row["path"][0].__setitem__(0, 1e300), "per_episode.scripted[0].path[0][0]: 1e+300, beyond"),
    (lambda row: row.update(path=[]), "per_episode.scripted[0]: not a path of 1 to 151 poses"),
    (lambda row: row.update(path=[[0.0, 0.0, 0.0]] * 152), "per_episode.scripted[0]: not a path of 1 to 151 poses"),
    (lambda row: row.update(path=[[0.0, 0.0]] * len(row["path"])), "path: poses are not (x, y, yaw)"),
    (lambda row: row.update(outcome={"a": 1}), "per_episode.scripted[0].outcome: expected a string"),
    (lambda row: row.update(outcome="lost"), "outcome 'lost' is not one of success, collision, timeout"),
])
def test_view_of_a_tampered_eval_report_is_one_line_naming_the_field(report, tmp_path, edit, message):
    one_line(invoke("view", str(tampered(report, tmp_path, edit)), "--save", str(tmp_path / "v.rrd")), message)
    assert not (tmp_path / "v.rrd").exists()


@pytest.fixture
def sweep(tmp_path) -> Path:
    root = tmp_path / "sweep"
    shutil.copytree(COMPARISON, root)
    return root


@pytest.mark.parametrize("name, old, new, message", [
    ("eval.json", '"path_length": ', '"path_length": ' + BIG + ', "x": ', "not a readable eval report"),
    ("eval.json", '"spl": ', '"spl": 1.7e308, "x": ', "beyond ±1e+15"),
    ("curve.json", '"step": ', '"step": ' + BIG + ', "x": ', "not a readable learning curve (points["),
    ("eval.json", '"success_rate": ', '"success_rate": 1e14, "loop_rate": ', "success_rate 1e+14 is outside [0, 1]"),
    ("curve.json", '"success_rate": ', '"success_rate": 1e14, "x": ', "a learning curve without a list of points"),
])
def test_sweep_report_of_a_tampered_cell_is_one_line(sweep, name, old, new, message):
    path = sweep / "cells" / "d3qn-seed0" / name
    path.write_text(path.read_text().replace(old, new, 1))
    for extra in ([], ["--json"], ["--plot", str(sweep / "curves.png")]):
        one_line(invoke("sweep", "report", str(sweep), *extra), str(path), message)


@pytest.mark.parametrize("name", ["spec.json", "cells/d3qn-seed0/eval.json", "cells/d3qn-seed0/curve.json"])
def test_sweep_report_never_follows_a_link_out_of_the_folder(sweep, tmp_path, name):
    outside = tmp_path / "outside.json"
    shutil.copy(sweep / name, outside)
    (sweep / name).unlink()
    (sweep / name).symlink_to(outside)
    one_line(invoke("sweep", "report", str(sweep)), f"{name}: leads outside")


# -- checkpoints ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A 60-step fast run that updates from step 32, with checkpoints at 30 and 60, beside its train.yaml."""
    folder = tmp_path_factory.mktemp("trained")
    config = train_preset("fast")
    config.steps, config.checkpoint_every = 60, 30
    config.agent.learning_starts = config.agent.batch_size
    (folder / "train.yaml").write_text(dump_config(config.validate()))
    result = invoke("train", "--config", str(folder / "train.yaml"), "--out", str(folder / "run"))
    assert result.exit_code == 0, result.output
    return folder


@pytest.fixture
def run(trained, tmp_path) -> Path:
    """A copy of the `trained` run for one test to tamper with; `resume` continues it."""
    shutil.copy(trained / "train.yaml", tmp_path / "train.yaml")
    shutil.copytree(trained / "run", tmp_path / "run", symlinks=True)
    return tmp_path / "run"


def resume(run: Path):
    return invoke("train", "--config", str(run.parent / "train.yaml"), "--steps", "90", "--resume", "--out", str(run))


def tamper(checkpoint: Path, edit) -> None:
    payload = torch.load(checkpoint, weights_only=True)
    edit(payload["agent"]["online"], payload)
    torch.save(payload, checkpoint)


TAMPERINGS = {
    "wrong shape": lambda online, _: online.__setitem__("lidar.weight_ih_l0", torch.zeros(3, 3)),
    "missing": lambda online, _: online.pop("lidar.weight_ih_l0"),
    "extra": lambda online, _: online.__setitem__("spare", torch.zeros(2)),
    "NaN": lambda online, _: online["lidar.weight_ih_l0"].fill_(float("nan")),
    "wrong dtype": lambda online, _: online.__setitem__("lidar.weight_ih_l0", online["lidar.weight_ih_l0"].double()),
    "optimizer moment": lambda _, payload: payload["agent"]["optimizer"]["state"][0].__setitem__(
        "exp_avg", torch.zeros(1)),
    "counter": lambda _, payload: payload.__setitem__("updates", "many"),
    "step beyond the budget": lambda _, payload: payload.__setitem__("step", 10**30),
    "learning rate": lambda _, payload: payload["agent"]["optimizer"]["param_groups"][0].__setitem__("lr", "x"),
    "replay count": lambda _, payload: payload["replay"].__setitem__("count", 10**30),
    "replay size": lambda _, payload: payload["replay"].__setitem__("size", -1),
    "priorities": lambda _, payload: payload["replay"]["priority_tree"].fill_(float("nan")),
    "replay actions": lambda _, payload: payload["replay"]["actions"].fill_(999),
    "episode in flight": lambda _, payload: payload.__setitem__("episode_actions", torch.zeros(10**6)),
    "loss sum": lambda _, payload: payload.__setitem__("loss_sum", "x"),
    "outcomes": lambda _, payload: payload.__setitem__("recent_outcomes", [5, 5, 5]),
    "target cache": lambda _, payload: payload["agent"]["target_cache"].__setitem__("rows", torch.arange(5.0)),
}


@pytest.mark.parametrize("how", TAMPERINGS)
def test_resume_passes_over_a_tampered_checkpoint_to_the_previous_one(run, how):
    tamper(last_checkpoint(run), TAMPERINGS[how])
    result = resume(run)
    assert result.exit_code == 0, result.output
    assert "step_000000060.pt: does not fit this run (" in result.output
    assert "resuming from step_000000030.pt, the newest intact checkpoint" in result.output


def test_resume_never_cuts_a_metrics_row_that_changed_since_the_checkpoint(run):
    metrics = run / "metrics.jsonl"
    text = metrics.read_text()
    metrics.write_text(text.replace('{"', '{"note": "a row made longer", "', 1))  # the first row, longer
    one_line(resume(run), "changed since the checkpoint")
    assert metrics.read_text().count("\n") == text.count("\n")


def test_resume_with_every_checkpoint_tampered_is_one_line(run):
    for checkpoint in (run / "checkpoints").glob("*.pt"):
        tamper(checkpoint, TAMPERINGS["NaN"])
    one_line(resume(run), "holds NaN or infinite values", "and no older checkpoint")


@pytest.mark.parametrize("how, message", [("NaN", "lidar.weight_ih_l0 holds NaN or infinite values"),
                                          ("wrong shape", "the network's torch.float32 (128, 10)")])
def test_eval_of_a_tampered_checkpoint_is_one_line(run, how, message):
    tamper(last_checkpoint(run), TAMPERINGS[how])
    one_line(invoke("eval", str(run), "--preset", "small", "--episodes", "1"), message)


def test_eval_of_a_run_never_follows_its_checkpoint_out_of_the_folder(run, tmp_path):
    checkpoint = last_checkpoint(run)
    shutil.move(checkpoint, tmp_path / "elsewhere.pt")
    checkpoint.symlink_to(tmp_path / "elsewhere.pt")
    one_line(invoke("eval", str(run), "--preset", "small", "--episodes", "1"), "leads outside")


def test_a_full_disk_while_a_checkpoint_is_written_is_one_line_and_loses_nothing(run, tmp_path):
    """RLIMIT_FSIZE makes every write past the limit fail as a full disk does (EFBIG for ENOSPC)."""
    before = last_checkpoint(run)
    size = before.stat().st_size

    def small_files() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # fail the write instead of killing the process
        resource.setrlimit(resource.RLIMIT_FSIZE, (size // 2, size // 2))

    command = [sys.executable, "-m", "qrkit_cli", "train", "--config", str(run.parent / "train.yaml"), "--steps", "90",
               "--resume", "--out", str(run)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(command, capture_output=True, text=True, preexec_fn=small_files, env=env, timeout=300)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "cannot write" in result.stderr and "the previous checkpoint is intact" in result.stderr
    assert last_checkpoint(run) == before and not list((run / "checkpoints").glob("*.partial"))
    again = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    assert last_checkpoint(run).name == "step_000000090.pt"


# -- work and memory -----------------------------------------------------------------------------------


@pytest.mark.parametrize("args, message", [
    (["--steps", "10000000000"], "steps: at most 10000000"),
    (["--steps", "1000000", "--checkpoint-every", "1"], "checkpoint_every: 1 makes 1000000 checkpoints"),
])
def test_training_beyond_what_a_run_can_hold_is_one_line(tmp_path, args, message):
    one_line(invoke("train", "--preset", "fast", "--out", str(tmp_path / "run"), *args), message)
    assert not (tmp_path / "run").exists()


def test_a_replay_larger_than_the_memory_available_is_refused_with_the_figure(tmp_path, monkeypatch):
    import qrkit.agents.agent

    monkeypatch.setattr(qrkit.agents.agent, "available_memory", lambda: 1 << 30)
    config = tmp_path / "big.yaml"
    config.write_text("agent: {replay_size: 200000}\n")  # the camera's frames: 1.3 GiB
    one_line(invoke("train", "--config", str(config), "--out", str(tmp_path / "run"), "--steps", "10"),
             "agent.replay_size: 200000 transitions take 1.3 GiB", "1.0 GiB available")


def test_a_config_number_that_could_not_be_read_back_is_refused(tmp_path):
    config = tmp_path / "c.yaml"
    config.write_text("reward: {collision_penalty: -1.0e+20}\n")
    one_line(invoke("config", "--config", str(config)), "reward.collision_penalty: -1e+20, beyond ±1e+15")


@pytest.mark.parametrize("name", ["qrkit/sample", "../../escape/x-v0", "/tmp/escape/x-v0", "a/./b-v0"])
def test_a_minari_id_that_could_lead_out_of_its_folder_is_refused_before_anything_is_made(tmp_path, monkeypatch,
                                                                                          name):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari" / "datasets"))
    one_line(invoke("export", str(ROOT / "datasets" / "sample-small"), "--out", name), "not a Minari dataset id")
    assert not (tmp_path / "minari").exists() and not Path("/tmp/escape").exists()


PEAK = """
import resource, sys
from pathlib import Path
import numpy as np
from qrkit.agents.checkpoint import save_checkpoint
from qrkit.agents.replay import ObservationSpec, ReplayBuffer
buffer = ReplayBuffer(30000, {"image": ObservationSpec((80, 80), np.uint8, stacked=True, state_name="frames")},
                      frame_stack=4)
for array in buffer._arrays().values():
    array.fill(1)  # every page faulted in, as a filled replay's are
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
save_checkpoint(Path(sys.argv[1]), {"replay": buffer.state_dict()})
print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - before) / buffer.nbytes)
"""


def test_a_checkpoint_is_written_without_a_second_copy_of_the_replay(tmp_path):
    """The peak resident memory while a 190 MB replay is checkpointed grows by a small part of it (it doubled when
    the state copied every array)."""
    result = subprocess.run([sys.executable, "-c", PEAK, str(tmp_path / "c.pt")], capture_output=True, text=True,
                            timeout=120, check=True)
    assert float(result.stdout) < 0.2


def test_an_evaluation_whose_report_could_not_be_read_back_is_refused_before_it_runs(tmp_path):
    one_line(invoke("eval", "scripted", "random", "--episodes", "2500", "--out", str(tmp_path / "r.json")),
             "2500 episodes of 2 policies", "give at most 2493 episodes on this task")
    spec = tmp_path / "spec.yaml"
    spec.write_text("task: {preset: paper}\nalgorithms: [d3qn]\nseeds: [0]\neval: {episodes: 6000}\n")
    one_line(invoke("sweep", "run", str(spec), "--out", str(tmp_path / "sweep")), "eval.episodes: 6000 episodes")
    assert not (tmp_path / "sweep").exists() and not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("args, message", [
    (["record", "--out", "d", "--episodes", "2000000"], "a dataset holds from 1 to 1000000 episodes"),
    (["record", "--out", "d", "--workers", "100000"], "'--workers': 100000 is not in the range 1<=x<=256"),
    (["eval", "scripted", "--workers", "100000"], "'--workers': 100000 is not in the range 1<=x<=256"),
    (["train", "--out", "r", "--threads", "100000"], "'--threads': 100000 is not in the range 1<=x<=1024"),
])
def test_options_that_would_start_more_work_than_any_machine_holds_are_one_line(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    one_line(invoke(*args), message)
    assert list(tmp_path.iterdir()) == []

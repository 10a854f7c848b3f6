"""The reproducible mode: refused where it is not in force, restarted into by --reproducible, recorded in
provenance; `qrkit doctor`. That the mode gives the same bytes on two CPU types: tests/test_agent_digest.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from qrkit import kernels
from qrkit.agents.checkpoint import last_checkpoint, load_checkpoint
from qrkit.errors import ConfigError
from qrkit.train.config import train_preset
from qrkit.train.loop import train
from qrkit_cli.main import cli

QRKIT = Path(sys.executable).parent / "qrkit"
SUPPORTED = kernels.unsupported() is None
BARE = {k: v for k, v in os.environ.items() if k not in kernels.REPRODUCIBLE_ENV}
"""This environment without the caps: where --reproducible must set them itself."""


def test_the_cpu_is_described_by_its_model_and_the_flags_that_choose_kernels():
    cpu = kernels.cpu()
    assert cpu["model"] and cpu["machine"] and isinstance(cpu["flags"], list)
    assert set(cpu["flags"]) <= set(kernels.SHOWN_FLAGS)


def test_without_the_variables_the_mode_is_not_in_force_and_training_in_it_is_refused(tmp_path, monkeypatch):
    for name in kernels.REPRODUCIBLE_ENV:
        monkeypatch.delenv(name, raising=False)
    problems = kernels.reproducible_problems()
    assert any(problem.startswith("MKL_CBWR=None instead of AVX2,STRICT") for problem in problems)
    config = train_preset("fast")
    config.steps, config.reproducible = 10, True
    with pytest.raises(kernels.KernelError, match="the reproducible mode is not in force .* --reproducible sets it"):
        train(tmp_path / "run", config.validate())
    assert not (tmp_path / "run").exists()
    result = CliRunner().invoke(cli, ["train", "--out", str(tmp_path / "cli"), "--preset", "fast", "--steps", "10",
                                      "--reproducible"])
    assert result.exit_code == 2 and result.output.count("\n") == 1
    assert "the reproducible mode is not in force" in result.output


def test_variables_set_after_torch_loaded_do_not_count(monkeypatch):
    import torch

    if torch.backends.cpu.get_cpu_capability() == "AVX2" or not SUPPORTED:
        pytest.skip("ATen runs AVX2 here anyway: a late variable cannot be told from an early one")
    for name, value in kernels.REPRODUCIBLE_ENV.items():
        monkeypatch.setenv(name, value)
    assert any("torch was loaded before the variables were set" in p for p in kernels.reproducible_problems())


def test_the_reproducible_mode_refuses_bfloat16():
    config = train_preset("fast")
    config.reproducible, config.agent.precision = True, "bfloat16"
    with pytest.raises(ConfigError, match="reproducible: .* has no bfloat16"):
        config.validate()


@pytest.mark.skipif(not SUPPORTED, reason=str(kernels.unsupported()))
def test_the_flag_restarts_qrkit_in_the_mode_and_the_run_records_it(tmp_path):
    root = tmp_path / "run"
    result = subprocess.run([str(QRKIT), "train", "--out", str(root), "--preset", "fast", "--steps", "120",
                             "--reproducible"], capture_output=True, text=True, env=BARE)
    assert result.returncode == 0, result.stderr
    settings = json.loads((root / "config.json").read_text())
    assert settings["config"]["reproducible"] is True
    assert {k: settings["machine"]["kernels"][k] for k in kernels.REPRODUCIBLE_ENV} == kernels.REPRODUCIBLE_ENV
    assert settings["machine"]["kernels"]["reproducible"] is True
    assert settings["machine"]["cpu"] == json.loads(json.dumps(kernels.cpu()))
    checkpoint = load_checkpoint(last_checkpoint(root))
    assert json.loads(checkpoint["machine"])["kernels"]["aten_capability"] == "AVX2"
    # The mode is part of the run: resuming without it is refused, with it accepted.
    again = subprocess.run([str(QRKIT), "train", "--out", str(root), "--preset", "fast", "--steps", "150",
                            "--resume"], capture_output=True, text=True, env=BARE)
    assert again.returncode == 2 and "config.reproducible (True then, False now)" in again.stderr
    again = subprocess.run([str(QRKIT), "train", "--out", str(root), "--preset", "fast", "--steps", "150",
                            "--resume", "--reproducible"], capture_output=True, text=True, env=BARE)
    assert again.returncode == 0, again.stderr
    assert json.loads((root / "config.json").read_text())["machine"] == settings["machine"]  # where it started


def test_a_run_folder_from_before_the_field_existed_resumes(tmp_path):
    config = train_preset("fast")
    config.steps, config.checkpoint_every = 60, 30
    root = tmp_path / "run"
    train(root, config.validate(), seed=1)
    settings = json.loads((root / "config.json").read_text())
    del settings["config"]["reproducible"], settings["config"]["agent"]["camera_projection"], settings["machine"]
    (root / "config.json").write_text(json.dumps(settings))
    config.steps = 90
    assert train(root, config.validate(), seed=1, resume=True).state.step == 90


@pytest.mark.skipif(not SUPPORTED, reason=str(kernels.unsupported()))
def test_doctor_prints_the_machine_and_matches_the_reference():
    result = subprocess.run([str(QRKIT), "doctor", "--json"], capture_output=True, text=True, env=BARE)
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout)
    assert set(report["versions"]) == {"qrkit", "torch", "numpy", "pybullet", "mcap", "rerun-sdk"}
    assert report["reproducible_mode"] == "supported"
    assert report["reference"]["matches"] is True and report["reference"]["computed"] == report["reference"][
        "expected"]
    text = subprocess.run([str(QRKIT), "doctor"], capture_output=True, text=True, env=BARE)
    assert text.returncode == 0
    assert "reference run" in text.stdout and "matches the recorded digest" in text.stdout


def test_doctor_exits_1_where_the_reference_cannot_run(monkeypatch):
    from qrkit.train import reference

    monkeypatch.setattr(kernels, "unsupported", lambda: "the CPU lacks avx2, fma, which the capped kernels need")
    assert not reference.check_reference().matches
    result = CliRunner().invoke(cli, ["doctor"])
    assert result.exit_code == 1
    assert "reference run (0 s): not run: the CPU lacks avx2" in result.output

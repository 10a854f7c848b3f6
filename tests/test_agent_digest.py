"""Seeded short trainings give the numbers recorded in tests/data/agent-numbers.json, for every observation
set and algorithm, the reference run of `qrkit doctor` and the committed agent (tests/digests.py computes them).

Each case is checked twice:

- **Bit for bit, in the reproducible mode** (`qrkit.kernels`: torch's kernels capped at AVX2, one thread), in
  a subprocess started with the caps, since torch reads them as it loads. This holds on any x86-64 CPU with
  AVX2 and FMA under torch 2.13.0: the record was made on an AVX2-only AMD EPYC from 395fdaf's code, and
  its four cases that a second CPU type computed in the same mode (an AVX-512 AMD EPYC,
  ../shared/second-cpu/digests.json, copied into the record) are the same bytes. A change that keeps the
  digests keeps every number: the parameters' creation order, the state dict's names and order, the
  forward passes, the loss and the update.
- **Within a tolerance, with this process's own kernels** (whatever MKL, oneDNN and ATen choose on this
  CPU): the losses, the priorities and the quantiles each within 1e-3 + 1e-3·|recorded|. On the recording
  machine three other kernel settings (the default; MKL COMPATIBLE with oneDNN SSE4.1 and ATen's default
  capability; oneDNN SSE4.1 alone) stayed within a third of it, while a change of the numerics moves
  them far past it (test_a_change_of_the_numerics_is_caught_by_the_tolerance).

Recorded afresh only from a commit whose numbers are trusted, never from the change under test:
`MKL_CBWR=AVX2,STRICT ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2 python tests/digests.py`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import digests
from qrkit import kernels
from qrkit.train.reference import REFERENCE_DIGEST, REFERENCE_TORCH

HERE = Path(__file__).resolve().parent
RECORD = json.loads((HERE / "data" / "agent-numbers.json").read_text())
RTOL = ATOL = 1e-3

pytestmark = pytest.mark.skipif(torch.__version__.split("+")[0] != RECORD["recorded_with"]["torch"].split("+")[0],
                                reason=f"numbers recorded with torch {RECORD['recorded_with']['torch']}")


def run_in_mode(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    """tests/digests.py (or `args`) in a fresh interpreter with the kernel variables `env`."""
    base = {k: v for k, v in os.environ.items() if k not in kernels.REPRODUCIBLE_ENV}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=900, cwd=HERE,
                          env={**base, **env, "PYTHONPATH": str(HERE)})


def close(actual: dict[str, list[float]], recorded: dict[str, list[float]]) -> list[str]:
    """The numbers of `actual` out of tolerance of `recorded`, by name, with their worst deviation."""
    far = []
    for name, values in recorded.items():
        a, r = np.asarray(actual[name], np.float64), np.asarray(values, np.float64)
        if a.shape != r.shape:
            far.append(f"{name}: {a.shape} values, recorded {r.shape}")
        elif not np.allclose(a, r, rtol=RTOL, atol=ATOL, equal_nan=True):  # no loss logged before learning: NaN
            far.append(f"{name}: off by up to {np.abs(a - r).max():.3g}")
    return far


@pytest.mark.skipif(kernels.unsupported() is not None, reason=str(kernels.unsupported()))
def test_the_reproducible_mode_gives_the_recorded_bytes_on_this_cpu():
    result = run_in_mode(kernels.REPRODUCIBLE_ENV, "digests.py")
    assert result.returncode == 0, result.stderr[-2000:]
    computed = json.loads(result.stdout)
    differ = [case for case in digests.CASES if computed[case]["digest"] != RECORD["cases"][case]["digest"]]
    assert not differ, f"{len(differ)} of {len(digests.CASES)} cases differ in the reproducible mode: {differ[:5]}"


def test_the_second_cpu_type_gave_the_same_bytes_in_the_reproducible_mode():
    second = RECORD["second_cpu"]["digests"]
    assert len(second) == 4
    assert {case: RECORD["cases"][case]["digest"] for case in second} == second


def test_doctors_reference_is_the_recorded_run():
    assert RECORD["cases"][digests.FAST_RUN]["digest"] == REFERENCE_DIGEST
    assert RECORD["recorded_with"]["torch"].startswith(REFERENCE_TORCH)


@pytest.mark.parametrize("case", digests.CASES)
def test_this_machines_kernels_give_the_recorded_numbers_within_the_tolerance(case, tmp_path):
    far = close(digests.record(case, tmp_path)["numbers"], RECORD["cases"][case]["numbers"])
    assert not far, far


@pytest.mark.parametrize("change", ["kappa", "layer order"])
def test_a_change_of_the_numerics_is_caught_by_the_tolerance(change, monkeypatch, tmp_path):
    case = "fast/camera+lidar/qr-d3qn/per/float32"
    if change == "kappa":  # the loss: the Huber threshold of eq. 8 moved by 2 %
        from qrkit.agents import agent

        loss = agent.quantile_huber_loss
        monkeypatch.setattr(agent, "quantile_huber_loss",
                            lambda z, target, tau, kappa: loss(z, target, tau, 1.02 * kappa))
    else:  # the head's layers: tanh for ReLU between its two dense layers
        from torch import nn

        from qrkit.agents import networks

        monkeypatch.setattr(networks, "_two_layers", lambda i, h, o: nn.Sequential(nn.Linear(i, h), nn.Tanh(),
                                                                                   nn.Linear(h, o)))
    assert close(digests.record(case, tmp_path)["numbers"], RECORD["cases"][case]["numbers"])


@pytest.mark.skipif(kernels.unsupported() is not None, reason="x86-64 kernel variables")
def test_the_tolerance_holds_under_kernels_capped_otherwise():
    """`make test` under a kernel setting other than this machine's default: the tolerance tests pass."""
    capped = {"ATEN_CPU_CAPABILITY": "default", "ONEDNN_MAX_CPU_ISA": "SSE41", "MKL_CBWR": "COMPATIBLE"}
    cases = ["fast/camera+lidar/qr-d3qn/per/float32", "paper-literal/camera+lidar/qr-d3qn/per/float32",
             "fast/lidar/qr-d3qn/uniform/float32", digests.FAST_RUN, digests.COMMITTED_AGENT]
    test = f"{__file__}::{test_this_machines_kernels_give_the_recorded_numbers_within_the_tolerance.__name__}"
    result = run_in_mode(capped, "-m", "pytest", "-q", "-p", "no:cacheprovider", *(f"{test}[{c}]" for c in cases))
    assert result.returncode == 0, result.stdout[-3000:]
    assert "5 passed" in result.stdout

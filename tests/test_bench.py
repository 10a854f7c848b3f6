"""The benchmarks run: a smoke run of each row that needs no extra package (sb3-contrib is the `bench` extra's).

A benchmark's baseline is code too, and it broke once unseen (the naive update stopped fitting `Update` when the
Q-bound instrument was added), so each row runs here at its `--quick` sizes; the numbers are not checked.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_agent_benchmarks_run_at_their_quick_sizes():
    result = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_agent.py"), "--quick", "--threads", "1",
                             "--only", "update,prefill,memory"], capture_output=True, text=True, timeout=300,
                            cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    for row in ("ratio qrkit / naive", "ratio prefill / mcap", "ratio replay / naive"):
        assert row in result.stdout, result.stdout


@pytest.mark.slow
def test_the_camera_run_benchmark_runs_a_short_training():
    result = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_camera_run.py"), "--steps", "1000",
                             "--skip", "0", "--variants", "1:float32"], capture_output=True, text=True, timeout=300,
                            cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "1 thread  float32" in result.stdout and "435000 steps in" in result.stdout, result.stdout

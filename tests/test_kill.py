"""A recording killed with SIGKILL loses at most the episodes in flight, and --resume completes it."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest

from killing import kill_when
from qrkit.config import preset
from qrkit.files import TEMP_SUFFIX
from qrkit.log.dataset import EPISODES, read_rows
from qrkit.log.validate import inspect_dataset
from qrkit.rollout.record import record_dataset

QRKIT = Path(sys.executable).parent / "qrkit"
EPISODES_TOTAL = 24
"""Enough that the moment each case kills at (two episodes in flight after six are listed) comes many times over:
with 12 it was once missed on a loaded machine, the recording finishing first."""


def _rows_on_disk(root: Path) -> int:
    try:
        return (root / EPISODES).read_text().count("\n")
    except FileNotFoundError:
        return 0


def _episodes_in_flight(root: Path) -> int:
    """Episode files being written: under their temporary name, not yet renamed into place."""
    try:
        return sum(1 for path in (root / "data").iterdir() if path.name.endswith(TEMP_SUFFIX))
    except FileNotFoundError:
        return 0


def _kill_when(root: Path, rows: int, in_flight: int, *extra: str) -> None:
    """SIGKILL the recording once `rows` episodes are listed and `in_flight` more are being written: the
    moment is chosen by what is on disk, so a fast or a loaded machine kills at the same point."""
    command = [str(QRKIT), "record", "--out", str(root), "--preset", "small", "--policy", "random",
               "--episodes", str(EPISODES_TOTAL), "--seed", "7", *extra]
    kill_when(command, lambda: _rows_on_disk(root) >= rows and _episodes_in_flight(root) >= in_flight,
              what="recording", poll=0.002)


def _check_complete_files(root: Path) -> list[dict]:
    """The rows, by episode, after checking each file against its row and the dataset as `qrkit info` does."""
    report = inspect_dataset(root)
    assert report.ok, report.problems  # a kill never leaves an INVALID dataset, only notes
    rows = sorted(read_rows(root), key=lambda row: row["episode"])
    for row in rows:
        data = (root / row["file"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == row["sha256"]
    return rows


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> list[dict]:
    root = tmp_path_factory.mktemp("whole")
    return record_dataset(root, preset("small"), episodes=EPISODES_TOTAL, seed=7, policy="random")


@pytest.mark.parametrize("workers, rows, in_flight", [("1", 3, 0), ("1", 3, 1), ("2", 3, 0), ("2", 3, 2), ("2", 6, 1)])
def test_sigkill_then_resume_equals_an_uninterrupted_recording(tmp_path, uninterrupted, workers, rows, in_flight):
    """Killed at different moments, between episodes and while episodes are being written: with 2 workers
    a later episode often finishes first, and is listed at once, so the dataset can have a gap but never
    an unlisted finished episode for long."""
    root = tmp_path / "killed"
    _kill_when(root, rows, in_flight, "--workers", workers)
    survivors = _check_complete_files(root)  # every indexed episode is whole
    assert rows <= len(survivors) < EPISODES_TOTAL
    by_episode = {row["episode"]: row for row in uninterrupted}
    assert survivors == [by_episode[row["episode"]] for row in survivors]

    result = subprocess.run(
        [str(QRKIT), "record", "--out", str(root), "--preset", "small", "--policy", "random",
         "--episodes", str(EPISODES_TOTAL), "--seed", "7", "--resume", "--workers", workers],
        capture_output=True, text=True,
    )
    assert result.returncode == 0, result.stderr
    assert _check_complete_files(root) == uninterrupted
    leftovers = sorted(p.name for p in (root / "data").iterdir())
    assert leftovers == [Path(row["file"]).name for row in uninterrupted]

"""Kill tests share one procedure: start a command, SIGKILL it the moment a condition holds."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path


def kill_when(command: list[str], ready: Callable[[], bool], *, what: str, poll: float = 0.01,
              timeout: float = 120) -> None:
    """Run `command` and SIGKILL it the moment `ready()` holds (evidence of work in flight, never a
    timer); fail if it ends or stalls first."""
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + timeout
    try:
        while not ready():
            assert process.poll() is None, f"the {what} ended before it could be killed"
            assert time.monotonic() < deadline, f"the {what} made no progress"
            time.sleep(poll)
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait()
    assert process.returncode == -signal.SIGKILL


def wait_unlocked(root: Path, *, timeout: float = 60) -> None:
    """Wait until no qrkit lock under `root` is held: a killed parent's children (the sweep's workers, told by
    PR_SET_PDEATHSIG) die on their own time, and on a loaded box that can be seconds; the kernel frees their
    flock the moment they are gone, so a free lock is the evidence, not a timer."""
    deadline = time.monotonic() + timeout
    for lock in root.rglob(".lock"):
        while True:
            try:
                fd = os.open(lock, os.O_RDONLY)
            except FileNotFoundError:
                break  # its holder left cleanly
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                assert time.monotonic() < deadline, f"{lock} is still held {timeout} s after the kill"
                time.sleep(0.05)
            finally:
                os.close(fd)

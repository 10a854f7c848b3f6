"""Kill tests share one procedure: start a command, SIGKILL it the moment a condition holds."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable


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

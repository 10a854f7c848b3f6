"""Progress of long commands: a tqdm bar on a terminal, status lines in a log file.

Off a terminal (`> train.log`, nohup, Slurm, CI) a bar is noise and tqdm draws none, which left a
paper run silent for hours. There, a one-line status goes to stderr every QRKIT_PROGRESS_SECONDS
seconds (default 30) and when the work is done.
"""

from __future__ import annotations

import os
import sys
import time

import click
from tqdm import tqdm

from qrkit.errors import QrkitError

DEFAULT_SECONDS = 30.0


class Progress:
    def __init__(self, desc: str, total: int | None, unit: str):
        self.desc, self.total, self.unit = desc, total, unit
        self.position = 0
        self._status = ""
        self._terminal = sys.stderr.isatty()
        self._bar = tqdm(total=total, desc=desc, unit=unit, leave=False) if self._terminal else None
        self._every = _seconds()
        self._started = self._last_line = time.monotonic()
        self._measured_rate: float | None = None
        self._line_position = 0

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc_info: object) -> None:
        if self._bar is not None:
            self._bar.close()
        elif exc_info[0] is None and self.position != self._line_position:  # the final state, once
            self._line()

    def grow(self, total: int) -> None:
        self.total = total
        if self._bar is not None:
            self._bar.total = total
            self._bar.refresh()

    def update(self, position: int, status: str = "", rate: float | None = None) -> None:
        """Done up to `position`, with a short status (success rate, loss, …) and, where the work
        measures its own speed (a resumed run knows where it started), that speed."""
        self.position, self._status, self._measured_rate = position, status, rate
        if self._bar is not None:
            self._bar.update(position - self._bar.n)
            self._bar.set_postfix_str(status)
        elif time.monotonic() - self._last_line >= self._every:
            self._line()

    def advance(self, status: str = "") -> None:
        self.update(self.position + 1, status)

    @property
    def rate(self) -> float:
        """Units per second since this command started."""
        if self._measured_rate is not None:
            return self._measured_rate
        return self.position / max(time.monotonic() - self._started, 1e-9)

    def _line(self) -> None:
        self._last_line, self._line_position = time.monotonic(), self.position
        done = f"{self.position}" if self.total is None else f"{self.position}/{self.total}"
        parts = [f"{self.desc}: {done} {self.unit}", f"{self.rate:.3g} {self.unit}/s"]
        if self.total:
            parts[0] += f" ({self.position / self.total:.0%})"
            if self.rate > 0 and self.position < self.total:
                parts.append(f"ETA {duration((self.total - self.position) / self.rate)}")
        line = ", ".join(parts) + (f"; {self._status}" if self._status else "")
        click.echo(f"{time.strftime('%H:%M:%S')} {line}", err=True)


def duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60:02d} min"


def _seconds() -> float:
    value = os.environ.get("QRKIT_PROGRESS_SECONDS", "")
    try:
        seconds = float(value) if value else DEFAULT_SECONDS
    except ValueError:
        raise QrkitError(f"QRKIT_PROGRESS_SECONDS={value!r}: not a number of seconds") from None
    if not seconds >= 0:
        raise QrkitError(f"QRKIT_PROGRESS_SECONDS={value!r}: must be >= 0")
    return seconds

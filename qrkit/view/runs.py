"""A run drawn on a world, and the two timelines every row is logged at.

`step` is a sequence (0 is the state after reset); `sim_time` is a duration, because sim time
restarts at 0 with every episode: it is elapsed time within the episode, not a date.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun as rr

from qrkit.palette import Colour


@dataclass(frozen=True)
class Run:
    """Where one run's rows go on a world, and how they look."""

    world: str
    """Entity root of the world, e.g. /worlds/0."""
    key: str
    """Entity-path part naming the run on that world."""
    label: str
    """What the viewer shows."""
    colour: Colour

    def series_name(self, name: str) -> str:
        """Series names carry the run: later inputs may put other runs into the same plot."""
        return f"{name} ({self.label})"


def time_columns(steps: np.ndarray, times_ns: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn("step", sequence=np.asarray(steps, np.int64)),
            rr.TimeColumn("sim_time", duration=np.asarray(times_ns, np.int64).astype("timedelta64[ns]"))]


def set_row_time(rec: rr.RecordingStream, step: int, time_ns: int) -> None:
    rec.set_time("step", sequence=int(step))
    rec.set_time("sim_time", duration=np.timedelta64(int(time_ns), "ns"))


def draw_series(rec: rr.RecordingStream, path: str, name: str, colour: Colour, steps: np.ndarray,
                times_ns: np.ndarray, values: np.ndarray) -> None:
    """One scalar series, all rows in one call."""
    rec.log(path, rr.SeriesLines(colors=[colour], names=[name]), static=True)
    rec.send_columns(path, indexes=time_columns(steps, times_ns), columns=rr.Scalars.columns(scalars=values))

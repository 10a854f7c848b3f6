"""A training run's curves from its metrics.jsonl: return, success rate (training's and held-out), loss, mean Q and
ε against env steps (offline: updates).

They go on their own `train_step` timeline: a run's steps count the whole training (tens of
thousands), an episode's `step` counts one episode, and one axis for both would squash the episodes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import rerun as rr

from qrkit.palette import Colour

TIMELINE = "train_step"
# metric entity name → (row kind, row key, title); `train` rows come every log_every steps.
CURVES = {
    "return": ("episode", "return", "episode return"),
    "success_rate": ("train", "success_rate", "success rate (last 100 episodes)"),
    "eval_success_rate": ("eval", "success_rate", "held-out success rate (greedy; eval_episodes worlds)"),
    "loss": ("train", "loss", "loss"),
    "q_mean": ("train", "q_mean", "mean Q(s, a) of the updates"),
    "epsilon": ("train", "epsilon", "ε"),
}


def curve(rows: list[dict[str, Any]], kind: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of `key` in rows of `kind`, leaving out rows where it is absent, null or NaN
    (loss before the first update, success rate before the first episode, ε when offline)."""
    points = [(row["step"], float(row[key])) for row in rows
              if row.get("kind") == kind and isinstance(row.get(key), (int, float)) and math.isfinite(row[key])]
    steps = np.array([p[0] for p in points], np.int64)
    return steps, np.array([p[1] for p in points], np.float64)


def draw_training(rec: rr.RecordingStream, key: str, label: str, colour: Colour,
                  rows: list[dict[str, Any]]) -> set[str]:
    """Log the run's curves under /training/<metric>/`key`; the metrics it had values for (a run
    from before a metric was logged lacks it)."""
    drawn = set()
    for metric, (kind, field, _) in CURVES.items():
        steps, values = curve(rows, kind, field)
        if not len(steps):
            continue
        path = f"/training/{metric}/{key}"
        rec.log(path, rr.SeriesLines(colors=[colour], names=[label]), static=True)
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, sequence=steps)],
                         columns=rr.Scalars.columns(scalars=values))
        drawn.add(metric)
    return drawn

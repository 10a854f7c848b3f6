"""The agent's return distribution at each logged state: every action's quantiles, the chosen one lit.

A bar chart per state whose x axis is the action id: action a's N quantiles stand side by side in
[a - 0.4, a + 0.4] in τ order, so each action reads as a small quantile function and the height
spread of its bars is the spread of its return. The chosen action's bars are a second chart in
their own colour. The mean of each action's quantiles (its Q-value) is also a time series.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from qrkit.view import style
from qrkit.view.runs import Run, draw_series, set_row_time

_SLOT = 0.8  # share of each action's unit slot its bars fill


def quantile_abscissa(actions: int, taus: np.ndarray) -> np.ndarray:
    """x of every (action, quantile) bar, (actions, N)."""
    return np.arange(actions)[:, None] + (np.asarray(taus, np.float64)[None, :] - 0.5) * _SLOT


def draw_quantiles(rec: rr.RecordingStream, run: Run, quantiles: Any,
                   action_table: tuple[tuple[float, float], ...]) -> None:
    """`quantiles` has `step` (T,), `time_ns` (T,), `taus` (N,), `values` (T, A, N) and `chosen` (T,)
    (`qrkit.log.reader.ActionQuantileLog`)."""
    values = np.asarray(quantiles.values, np.float32)
    _, actions, n = values.shape
    x = quantile_abscissa(actions, quantiles.taus)  # (A, N)
    widths = np.full((actions, n), _SLOT / n, np.float32)
    base = f"{run.world}/quantiles/{run.key}"
    for k in range(len(values)):
        set_row_time(rec, quantiles.step[k], quantiles.time_ns[k])
        chosen = int(quantiles.chosen[k])
        others = np.arange(actions) != chosen
        rec.log(f"{base}/actions", rr.BarChart(values[k][others].ravel(), abscissa=x[others].ravel(),
                                               widths=widths[others].ravel(), color=run.colour))
        rec.log(f"{base}/chosen", rr.BarChart(values[k, chosen], abscissa=x[chosen], widths=widths[chosen],
                                              color=style.CHOSEN))
    rec.reset_time()
    means = values.mean(axis=2)  # (T, A): Q(s, a) = E[Z(s, a)], the mean over the quantile midpoints
    for a in range(actions):
        name = f"a{a}"
        if len(action_table) == actions:
            name += f" (v {action_table[a][0]:g}, ω {action_table[a][1]:g})"
        draw_series(rec, f"{run.world}/q_mean/{run.key}/a{a}", run.series_name(name), style.hue(a, actions),
                    quantiles.step, quantiles.time_ns, means[:, a])

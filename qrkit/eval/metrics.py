"""The metric registry: every metric an eval report aggregates, compares or a sweep reports, described once.

Each `Metric` says what one episode contributes (`value`, read from an `EpisodeResult` or a report's
`EpisodeRecord`, which share those attributes), which episodes it is taken over (all, the successes, or the
rounds run within a step budget), how two policies are paired on it, which way is better, and its label and
unit in tables. `summarize` builds a policy's `Aggregate` from it, `qrkit.eval.compare` the paired bootstrap,
`qrkit.sweep.report` the statistics across seeds, and the tables their labels and formats (the eval table
shows the metrics `cli/tables.py` names). docs/architecture.md says what a new metric touches;
docs/eval-report.md defines every field.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from qrkit.rollout.metrics import EpisodeResult, Rounds


def _mean(x: np.ndarray, budget: int | None) -> float:
    return float(x.mean())


def _relative_means(b: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p.mean(axis=-1) / b.mean(axis=-1) - 1


def _difference_of_means(b: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p.mean(axis=-1) - b.mean(axis=-1)


def _relative_rounds(b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rounds in a budget ∝ 1 / mean steps per round."""
    return b.mean(axis=-1) / p.mean(axis=-1) - 1


def _relative_goal_rate(b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Goals in a budget ∝ successes / steps; columns are (steps, success)."""
    return (p[..., 1].sum(-1) / p[..., 0].sum(-1)) / (b[..., 1].sum(-1) / b[..., 0].sum(-1)) - 1


@dataclass(frozen=True)
class Metric:
    name: str
    """Its key in comparisons and sweep reports."""
    label: str
    """Its name in sentences and tables."""
    unit: str
    """Shown in brackets after the label in tables ("m"); "" for a rate, a count or a score."""
    over: str
    """The episodes it is taken over: "episodes" (all), "successes" (in a comparison: the worlds both policies
    succeed on), or "rounds" (the step-budget run; in a comparison: the worlds both drove)."""
    value: Callable[[Any], Any]
    """What one episode contributes: a number, or a row of numbers for `estimate`."""
    aggregate: str | None
    """Its field of `Aggregate` (the report's key); None for a rounds metric, read from the `Rounds` field of its
    `name`."""
    paired: str | None = None
    """"relative" (policy / baseline − 1) or "difference" (policy − baseline): how two policies (or two
    algorithms on one seed) are compared; None: reported, not compared."""
    higher_is_better: bool = True
    words: tuple[str, str] = ("lower", "higher")
    """Words for a policy value below / above the baseline's."""
    in_sweep: bool = False
    """Whether a sweep reports it across seeds (it must be `paired`). Across seeds a metric over successes is
    paired as relative means over the worlds both seeds' agents reached, whatever `estimate` says."""
    estimate: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    """The statistic of (baseline, policy) samples over the last axis (resamples stack in front); by default the
    relative or difference of means, as `paired` says."""
    shown: Callable[[np.ndarray, int | None], float] = _mean
    """Each policy's own value in a comparison, from its paired sample and the step budget."""
    digits: str = ".2f"
    """How tables show a value (a format spec; "%" for a rate in percent; ".0f" for a count)."""
    short: str = ""
    """The label in a narrow column (the eval table's), where it differs: "route" for route length."""

    def __post_init__(self) -> None:
        if self.in_sweep and self.paired is None:
            raise ValueError(f"metric {self.name}: a sweep compares what it reports, so in_sweep needs paired")

    @property
    def heading(self) -> str:
        """Its label in tables: with the unit, "route length (m)"."""
        return f"{self.label} ({self.unit})" if self.unit else self.label

    @property
    def column(self) -> str:
        """Its heading in a narrow column: the short label, with the unit, "route (m)"."""
        label = self.short or self.label
        return f"{label} ({self.unit})" if self.unit else label

    @property
    def statistic(self) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        if self.estimate is not None:
            return self.estimate
        return _relative_means if self.paired == "relative" else _difference_of_means

    def of(self, aggregate: Aggregate) -> float | None:
        """The metric in a policy's aggregate (None where undefined: a mean over no success, no step budget)."""
        if self.aggregate is not None:
            value = getattr(aggregate, self.aggregate)
            return None if value is None else float(value)
        if aggregate.rounds is None:
            return None
        return float(getattr(aggregate.rounds, self.name))

    def format(self, value: float | None, *, estimate: bool = False) -> str:
        """`value` as tables show it; an `estimate` over seeds (a mean of counts) takes one more decimal."""
        if value is None:
            return "-"
        if self.digits == "%":
            return f"{value:.1%}"
        return format(value, ".1f" if estimate and self.digits == ".0f" else self.digits)


METRICS = (
    Metric("route_length", "route length", "m", "successes", lambda r: r.path_length, "mean_path_length",
           "relative", higher_is_better=False, words=("shorter", "longer"), in_sweep=True, short="route"),
    Metric("avoidance_path", "obstacle-avoidance path", "m", "successes", lambda r: r.avoidance_path,
           "mean_avoidance_path", "relative", higher_is_better=False, words=("shorter", "longer"), in_sweep=True,
           short="avoidance"),
    Metric("pace", "pace", "m/step", "successes", lambda r: r.pace, "mean_pace", "relative",
           words=("slower", "faster"), in_sweep=True, digits=".3f"),
    Metric("success_rate", "success rate", "", "episodes", lambda r: float(r.success), "success_rate",
           "difference", in_sweep=True, digits="%", short="success"),
    Metric("spl", "SPL", "", "episodes", lambda r: r.spl, "spl", "difference", in_sweep=True),
    Metric("rounds", "rounds", "", "rounds", lambda r: r.steps, None, "relative", words=("fewer", "more"),
           in_sweep=True, estimate=_relative_rounds, shown=lambda x, budget: budget / x.mean(), digits=".0f"),
    Metric("goals", "goals reached", "", "rounds", lambda r: (r.steps, float(r.success)), None, "relative",
           words=("fewer", "more"), estimate=_relative_goal_rate,
           shown=lambda x, budget: budget * x[:, 1].sum() / x[:, 0].sum(), digits=".0f", short="goals"),
    Metric("collision_rate", "collision rate", "", "episodes", lambda r: float(r.outcome == "collision"),
           "collision_rate", higher_is_better=False, digits="%", short="collision"),
    Metric("timeout_rate", "timeout rate", "", "episodes", lambda r: float(r.outcome == "timeout"), "timeout_rate",
           higher_is_better=False, digits="%", short="timeout"),
    Metric("loop_rate", "loop rate", "", "episodes", lambda r: float(r.loop), "loop_rate", higher_is_better=False,
           digits="%", short="loop"),
    Metric("steps", "steps", "", "episodes", lambda r: r.steps, "mean_steps", digits=".1f"),
    Metric("return", "return", "", "episodes", lambda r: r.episode_return, "mean_return", digits=".1f"),
    Metric("straight_line_distance", "straight-line distance", "m", "episodes", lambda r: r.straight_line_distance,
           "mean_straight_line_distance", short="straight line"),
)
BY_NAME = {metric.name: metric for metric in METRICS}
COMPARED = tuple(metric for metric in METRICS if metric.paired is not None)
IN_SWEEP = tuple(metric for metric in METRICS if metric.in_sweep)


@dataclass(frozen=True)
class Aggregate:
    """A policy's metrics over its evaluation episodes (the report's `aggregate.<policy>`)."""

    episodes: int
    successes: int
    success_rate: float
    collision_rate: float
    timeout_rate: float
    mean_steps: float
    mean_return: float
    spl: float
    mean_straight_line_distance: float
    mean_path_length: float | None
    """Over successful episodes: None without one."""
    mean_avoidance_path: float | None
    loop_rate: float | None = None
    """None in a report from before loops were counted."""
    rounds: Rounds | None = None
    """The rounds run, with a step budget."""
    mean_pace: float | None = None
    """Metres per step over successful episodes: None without one, and in a report from before the pace was
    kept (its comparisons, reading each episode's path and steps, still have it)."""

    def check(self) -> None:
        """Raise ValueError for values no evaluation gives: a rate or SPL outside [0, 1], rates that do not add up,
        a negative length or step count, counts that do not fit together."""
        for name in ("success_rate", "collision_rate", "timeout_rate", "loop_rate", "spl"):
            value = getattr(self, name)
            if value is not None and not 0 <= value <= 1:
                raise ValueError(f"{name} {value:g} is outside [0, 1]")
        if abs(self.success_rate + self.collision_rate + self.timeout_rate - 1) > 1e-9:
            raise ValueError("success, collision and timeout rates do not add up to 1")
        for name in ("mean_steps", "mean_straight_line_distance", "mean_path_length", "mean_pace"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} {value:g} is negative")
        if not 0 <= self.successes <= self.episodes or self.episodes < 1:
            raise ValueError(f"{self.successes} successes of {self.episodes} episodes")
        if abs(self.success_rate - self.successes / self.episodes) > 1e-9:
            raise ValueError(f"success_rate {self.success_rate:g} is not {self.successes} of {self.episodes}")
        if self.rounds is not None:
            self.rounds.check()


def summarize(results: list[EpisodeResult], rounds: Rounds | None = None) -> Aggregate:
    """Every aggregated metric of `METRICS` over its episodes (a mean over none is None), and the rounds run."""
    if not results:
        raise ValueError("no episodes to summarise")
    episodes = {"episodes": results, "successes": [r for r in results if r.success]}
    values: dict[str, Any] = {}  # a mean over no episodes is None only for a metric over successes
    for metric in METRICS:
        if metric.aggregate is not None:
            taken = episodes[metric.over]
            values[metric.aggregate] = float(np.mean([metric.value(r) for r in taken])) if taken else None
    return Aggregate(episodes=len(results), successes=len(episodes["successes"]), rounds=rounds, **values)

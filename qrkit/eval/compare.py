"""Paired comparisons of two policies on the same worlds, with bootstrap confidence intervals.

Resampling picks worlds (with replacement) and takes both policies' episodes on each picked
world together, so how hard a world is cancels out of the difference. docs/eval-report.md lists
the metrics and which episodes each uses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from qrkit.eval.metrics import COMPARED, Metric
from qrkit.rollout.metrics import EpisodeResult

RESAMPLES = 10_000
CONFIDENCE = 0.95
MIN_PAIRED = 5
"""Fewer paired worlds than this give no interval: a bootstrap of 1-4 values says nothing."""
_CHUNK = 1_000_000  # resampled values per batch, to bound memory for many worlds


@dataclass(frozen=True)
class MetricComparison:
    """One metric, policy against baseline, on their paired episodes (docs/eval-report.md)."""

    statistic: str
    """What `ci95` bounds: "relative" (policy / baseline − 1) or "difference" (policy − baseline)."""
    baseline: float | None
    policy: float | None
    """Each policy's value on the paired episodes (None with none)."""
    difference: float | None
    relative: float | None
    ci95: tuple[float, float] | None
    """The paired bootstrap's percentile interval of `statistic` (None with too few worlds)."""
    paired: int
    """The worlds both values come from."""
    verdict: str


def paired_bootstrap(
    statistic: Callable[[np.ndarray, np.ndarray], np.ndarray],
    baseline: np.ndarray,
    policy: np.ndarray,
    *,
    resamples: int = RESAMPLES,
    seed: int = 0,
    confidence: float = CONFIDENCE,
) -> tuple[float, tuple[float, float] | None]:
    """`statistic` on the paired samples, and its percentile interval over world resamples.

    baseline, policy: (worlds, ...) arrays, row i from world i. `statistic(b, p)` maps (R, worlds,
    ...) resamples to (R,) values. Resamples where the statistic is undefined (a mean of zero in a
    ratio) are dropped; with more than half of them undefined, or fewer than MIN_PAIRED worlds, there
    is no interval.
    """
    if len(baseline) != len(policy):
        raise ValueError("paired samples must have the same length")
    n = len(baseline)
    if n == 0:
        return float("nan"), None
    with np.errstate(divide="ignore", invalid="ignore"):
        point = float(statistic(baseline[None], policy[None])[0])
    if n < MIN_PAIRED or not np.isfinite(point):
        return point, None
    rng = np.random.default_rng(seed)
    per_chunk = max(1, _CHUNK // n)
    chunks = []
    for start in range(0, resamples, per_chunk):
        picks = rng.integers(0, n, size=(min(per_chunk, resamples - start), n))
        with np.errstate(divide="ignore", invalid="ignore"):
            chunks.append(statistic(baseline[picks], policy[picks]))
    values = np.concatenate(chunks)
    values = values[np.isfinite(values)]
    if len(values) * 2 < resamples:
        return point, None
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return point, (float(low), float(high))


def compare(baseline: list[EpisodeResult], policy: list[EpisodeResult], *, step_budget: int | None = None,
            baseline_rounds: list[EpisodeResult] | None = None, policy_rounds: list[EpisodeResult] | None = None,
            resamples: int = RESAMPLES, seed: int = 0) -> dict[str, MetricComparison]:
    """Every compared metric of the registry (rounds and goals only with a step budget), paired by episode index."""
    if [r.episode for r in baseline] != [r.episode for r in policy]:
        raise ValueError("compare needs both policies' results on the same episodes")
    pairs = {"successes": [(b, p) for b, p in zip(baseline, policy) if b.success and p.success],
             "episodes": list(zip(baseline, policy))}
    if step_budget is not None:
        assert baseline_rounds is not None and policy_rounds is not None  # given with a step budget
        pairs["rounds"] = list(zip(baseline_rounds, policy_rounds))  # zip stops at the shorter: the shared worlds
    report = {}
    for metric in COMPARED:
        if metric.over in pairs:
            b = np.array([metric.value(x) for x, _ in pairs[metric.over]], dtype=np.float64)
            p = np.array([metric.value(y) for _, y in pairs[metric.over]], dtype=np.float64)
            report[metric.name] = _entry(metric, b, p, step_budget, resamples, seed)
    return report


def _entry(metric: Metric, b: np.ndarray, p: np.ndarray, step_budget: int | None, resamples: int,
           seed: int) -> MetricComparison:
    assert metric.paired is not None  # a compared metric
    n = len(b)
    if n == 0:
        return MetricComparison(metric.paired, None, None, None, None, None, 0,
                                f"{metric.label}: not comparable, no world where both policies qualify")
    base, pol = (float(metric.shown(x, step_budget)) for x in (b, p))
    relative = pol / base - 1 if base != 0 else None
    point, interval = paired_bootstrap(metric.statistic, b, p, resamples=resamples, seed=seed)
    return MetricComparison(metric.paired, base, pol, pol - base, relative, interval, n,
                            verdict(metric, None if not np.isfinite(point) else point, interval))


def verdict(metric: Metric, point: float | None, interval: tuple[float, float] | None) -> str:
    """A plain sentence: the direction when the interval excludes 0, else 'no clear difference'."""
    show = (lambda x: f"{x:+.1%}") if metric.paired == "relative" else (
        (lambda x: f"{x * 100:+.1f} points") if metric.name == "success_rate" else (lambda x: f"{x:+.3f}"))
    if point is None:
        return f"{metric.label}: not comparable (the baseline's value is 0)"
    if interval is None:
        return f"{metric.label} {show(point)}: too few worlds for an interval"
    low, high = interval
    ci = f"95% CI {show(low)} to {show(high)}"
    if low > 0 or high < 0:
        word = metric.words[1] if low > 0 else metric.words[0]
        return f"{metric.label} {word}: {show(point)} ({ci})"
    return f"{metric.label}: no clear difference, {show(point)} ({ci})"

"""Statistics across training seeds, the way rliable reports them (Agarwal et al., NeurIPS 2021).

Scores are one value per training seed. The interquartile mean (IQM) is the 25 % trimmed mean (as
`scipy.stats.trim_mean(x, 0.25)`: ⌊n/4⌋ values cut from each end); intervals are percentile
bootstraps over seeds (with one task, rliable's stratified bootstrap is this plain bootstrap); the
probability of improvement is P(X > Y) + ½ P(X = Y) over independent draws of one seed of each, its
interval from resampling both sets of seeds independently. tests/test_sweep_stats.py holds these
numbers against rliable itself.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

RESAMPLES = 10_000
CONFIDENCE = 0.95


def iqm(scores: np.ndarray) -> np.ndarray:
    """Interquartile mean over the last axis: (..., seeds) → (...)."""
    scores = np.sort(np.asarray(scores, dtype=np.float64), axis=-1)
    cut = scores.shape[-1] // 4
    return scores[..., cut:scores.shape[-1] - cut].mean(axis=-1)


def mean(scores: np.ndarray) -> np.ndarray:
    return np.asarray(scores, dtype=np.float64).mean(axis=-1)


AGGREGATES: dict[str, Callable[[np.ndarray], np.ndarray]] = {"mean": mean, "iqm": iqm}


def _percentiles(values: np.ndarray, confidence: float) -> tuple[float, float]:
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def bootstrap_interval(scores: np.ndarray, aggregate: Callable[[np.ndarray], np.ndarray], *,
                       resamples: int = RESAMPLES, seed: int = 0,
                       confidence: float = CONFIDENCE) -> tuple[float, float] | None:
    """Percentile interval of `aggregate` over seed resamples; None for fewer than 2 seeds."""
    scores = np.asarray(scores, dtype=np.float64)
    if len(scores) < 2:
        return None
    picks = np.random.default_rng(seed).integers(0, len(scores), size=(resamples, len(scores)))
    return _percentiles(aggregate(scores[picks]), confidence)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + ½ P(X = Y) over the last axes: (..., n) and (..., m) → (...)."""
    x = np.asarray(x, dtype=np.float64)[..., :, None]
    y = np.asarray(y, dtype=np.float64)[..., None, :]
    return ((x > y) + 0.5 * (x == y)).mean(axis=(-2, -1))


def improvement_interval(x: np.ndarray, y: np.ndarray, *, resamples: int = RESAMPLES, seed: int = 0,
                         confidence: float = CONFIDENCE) -> tuple[float, float] | None:
    """Percentile interval of the probability of improvement, X's and Y's seeds resampled independently."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if len(x) < 2 or len(y) < 2:
        return None
    rng = np.random.default_rng(seed)
    xs = x[rng.integers(0, len(x), size=(resamples, len(x)))]
    ys = y[rng.integers(0, len(y), size=(resamples, len(y)))]
    return _percentiles(probability_of_improvement(xs, ys), confidence)

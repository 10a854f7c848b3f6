"""The statistics across seeds: closed-form cases by hand, and the same numbers as rliable."""

from __future__ import annotations

import numpy as np
import pytest

from qrkit.sweep import stats

SCORES_X = np.array([0.9, 0.95, 0.7, 0.88, 0.99, 0.6, 0.93, 0.91, 0.85, 0.97])
SCORES_Y = np.array([0.8, 0.9, 0.75, 0.5, 0.95, 0.62, 0.7, 0.9, 0.85, 0.6])


def test_iqm_by_hand():
    # 8 seeds: the 2 lowest and the 2 highest are cut, the middle 4 averaged
    assert stats.iqm(np.array([10, 1, 3, 2, 8, 4, 100, 5])) == pytest.approx((3 + 4 + 5 + 8) / 4)
    assert stats.iqm(np.array([1.0, 2.0, 3.0])) == pytest.approx(2.0)  # fewer than 4: the plain mean
    # resamples along the first axis, one IQM each
    assert stats.iqm(np.array([[1, 2, 3, 4], [4, 4, 4, 40]])).tolist() == [2.5, 4.0]


def test_probability_of_improvement_by_hand():
    # pairs (x, y): 3 > 1, 3 > 2, 3 = 3 counts a half, 0 loses to all three
    assert stats.probability_of_improvement(np.array([3.0, 0.0]), np.array([1.0, 2.0, 3.0])) == pytest.approx(2.5 / 6)
    assert stats.probability_of_improvement(SCORES_X, SCORES_X) == pytest.approx(0.5)


def test_a_bootstrap_needs_two_seeds_and_is_seeded():
    assert stats.bootstrap_interval(np.array([0.5]), stats.iqm) is None
    assert stats.improvement_interval(np.array([0.5]), SCORES_Y) is None
    first = stats.bootstrap_interval(SCORES_X, stats.iqm, seed=3)
    assert first == stats.bootstrap_interval(SCORES_X, stats.iqm, seed=3)
    low, high = first
    assert low <= stats.iqm(SCORES_X) <= high
    assert stats.bootstrap_interval(np.full(5, 0.7), stats.mean) == pytest.approx((0.7, 0.7))


@pytest.mark.filterwarnings("ignore::FutureWarning")  # arch, under rliable, deprecates random_state
def test_the_numbers_are_rliables():
    rly = pytest.importorskip("rliable.library")
    metrics = pytest.importorskip("rliable.metrics")
    x, y = SCORES_X[:, None], SCORES_Y[:, None]  # rliable's (runs, tasks), one task
    assert stats.iqm(SCORES_X) == pytest.approx(metrics.aggregate_iqm(x))
    assert stats.probability_of_improvement(SCORES_X, SCORES_Y) == pytest.approx(
        metrics.probability_of_improvement(x, y))
    # The intervals come from different random draws; with 20000 resamples each, their ends agree to
    # well within a hundredth here (the bootstrap distribution's percentiles are stable to ~0.003).
    state = np.random.RandomState(0)
    _, theirs = rly.get_interval_estimates({"x": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=20000,
                                           random_state=state)
    assert stats.bootstrap_interval(SCORES_X, stats.iqm, resamples=20000) == pytest.approx(
        tuple(theirs["x"][:, 0]), abs=0.01)
    _, theirs = rly.get_interval_estimates(
        {"x,y": (x, y)}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=5000,
        random_state=state)
    assert stats.improvement_interval(SCORES_X, SCORES_Y, resamples=5000) == pytest.approx(
        tuple(theirs["x,y"][:, 0]), abs=0.03)

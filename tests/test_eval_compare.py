"""Paired bootstrap comparisons on synthetic data with known differences."""

from __future__ import annotations

import numpy as np
import pytest

from qrkit.eval.compare import MIN_PAIRED, compare, paired_bootstrap, verdict
from qrkit.eval.metrics import BY_NAME, _difference_of_means, _relative_means
from qrkit.rollout.metrics import EpisodeResult

ROUTE = BY_NAME["route_length"]


def worlds(n: int, seed: int = 0) -> np.ndarray:
    """Route lengths that vary a lot from world to world (10-30 m)."""
    return np.random.default_rng(seed).uniform(10, 30, n)


def test_a_known_relative_difference_is_recovered_with_a_tight_paired_interval():
    base = worlds(200)
    noise = np.random.default_rng(1).normal(0, 0.01, 200)
    policy = base * (0.95 + noise)  # 5 % shorter on every world, give or take 1 %
    point, (low, high) = paired_bootstrap(_relative_means, base, policy)
    assert point == pytest.approx(-0.05, abs=0.003)
    assert low < -0.05 < high
    assert high - low < 0.01
    assert high < 0  # the interval excludes 0: a real difference


def test_pairing_removes_world_difficulty_that_would_hide_the_difference():
    base = worlds(60)
    policy = base * 0.97 + np.random.default_rng(2).normal(0, 0.05, 60)
    _, (low, high) = paired_bootstrap(_relative_means, base, policy)
    assert high < 0
    # Unpaired (policy values shuffled across worlds), the world-to-world spread swamps 3 %.
    shuffled = np.random.default_rng(3).permutation(policy)
    assert np.std(shuffled - base) > 10 * np.std(policy - base)


def test_no_difference_gives_an_interval_around_zero():
    base = worlds(100)
    policy = base + np.random.default_rng(4).normal(0, 1.0, 100)
    point, (low, high) = paired_bootstrap(_difference_of_means, base, policy)
    assert low < 0 < high
    assert abs(point) < 0.3


def test_the_interval_covers_the_truth_about_95_percent_of_the_time():
    rng = np.random.default_rng(5)
    covered = 0
    trials = 200
    for trial in range(trials):
        base = rng.uniform(10, 30, 40)
        policy = base - 1.0 + rng.normal(0, 2.0, 40)  # true mean difference: -1
        _, (low, high) = paired_bootstrap(_difference_of_means, base, policy, resamples=1000, seed=trial)
        covered += low <= -1.0 <= high
    assert 0.88 <= covered / trials <= 0.99


def test_the_bootstrap_is_deterministic_for_a_seed():
    base, policy = worlds(30), worlds(30, seed=9)
    assert paired_bootstrap(_relative_means, base, policy, seed=7) == paired_bootstrap(
        _relative_means, base, policy, seed=7)
    assert paired_bootstrap(_relative_means, base, policy, seed=7) != paired_bootstrap(
        _relative_means, base, policy, seed=8)


def test_too_few_or_no_paired_worlds_give_no_interval():
    base = worlds(MIN_PAIRED - 1)
    assert paired_bootstrap(_relative_means, base, base * 0.9)[1] is None
    point, interval = paired_bootstrap(_relative_means, np.zeros(0), np.zeros(0))
    assert np.isnan(point) and interval is None


def test_verdicts_say_the_direction_only_when_the_interval_excludes_zero():
    assert verdict(ROUTE, -0.0495, (-0.07, -0.03)) == "route length shorter: -5.0% (95% CI -7.0% to -3.0%)"
    assert verdict(ROUTE, 0.02, (-0.01, 0.05)).startswith("route length: no clear difference, +2.0%")
    assert "too few worlds" in verdict(ROUTE, 0.02, None)


def episode(k: int, outcome: str, path_length: float, steps: int) -> EpisodeResult:
    return EpisodeResult(episode=k, seed=k, outcome=outcome, steps=steps, episode_return=0.0, path_length=path_length,
                         straight_line_distance=10.0, shortest_path_length=9.0, path=np.zeros((steps + 1, 3)))


def test_compare_pairs_by_world_and_uses_successes_for_route_length():
    lengths = worlds(20)
    baseline = [episode(k, "success", lengths[k], 40) for k in range(20)]
    # The policy: 10 % shorter, twice as fast per round, but fails on world 0.
    policy = [episode(k, "collision" if k == 0 else "success", lengths[k] * 0.9, 20) for k in range(20)]
    result = compare(baseline, policy, step_budget=400, baseline_rounds=baseline, policy_rounds=policy)
    assert list(result) == ["route_length", "avoidance_path", "pace", "success_rate", "spl", "rounds", "goals"]
    assert result["pace"].relative == pytest.approx(0.8)  # 0.9 of the metres in half the steps
    assert result["pace"].verdict.startswith("pace faster: +80.0%")
    route = result["route_length"]
    assert route.paired == 19
    assert route.relative == pytest.approx(-0.1)
    assert route.ci95 == pytest.approx((-0.1, -0.1))
    assert route.verdict.startswith("route length shorter: -10.0%")
    assert result["success_rate"].difference == pytest.approx(-0.05)
    rounds = result["rounds"]
    assert (rounds.baseline, rounds.policy, rounds.relative) == pytest.approx((10.0, 20.0, 1.0))
    assert rounds.verdict.startswith("rounds more: +100.0%")
    assert result["goals"].policy == pytest.approx(400 * 19 / 400)


def test_compare_without_common_successes_says_so():
    baseline = [episode(k, "collision", 3.0, 10) for k in range(6)]
    policy = [episode(k, "success", 12.0, 50) for k in range(6)]
    route = compare(baseline, policy)["route_length"]
    assert route.paired == 0 and route.relative is None and route.ci95 is None
    assert "not comparable" in route.verdict
    with pytest.raises(ValueError, match="same episodes"):
        compare(baseline, policy[:5])

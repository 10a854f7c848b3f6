"""Reference policies and the evaluation loop: seeded, paired, and the scripted one works."""

from __future__ import annotations

from qrkit.config import preset
from qrkit.eval import evaluate, summarize
from qrkit.seeding import episode_seed


def test_episode_seeds_are_stable_and_distinct():
    seeds = [episode_seed(0, k) for k in range(100)]
    assert len(set(seeds)) == 100
    assert seeds == [episode_seed(0, k) for k in range(100)]
    assert episode_seed(1, 0) != episode_seed(0, 0)


def _results(policy: str, episodes: int, seed: int):
    return evaluate(preset("small"), [policy], episodes, seed)[0].evaluated


def test_evaluation_is_reproducible_and_paired():
    first, again = _results("random", 3, 5), _results("random", 3, 5)
    assert [r.to_dict() for r in first] == [r.to_dict() for r in again]
    scripted = _results("scripted", 3, 5)
    # Paired: the same worlds, so the same straight-line start–goal distances.
    assert [r.straight_line_distance for r in scripted] == [r.straight_line_distance for r in first]


def test_scripted_policy_beats_random_on_the_small_world():
    scripted, random = summarize(_results("scripted", 12, 0)), summarize(_results("random", 12, 0))
    assert scripted.success_rate >= 0.6
    assert scripted.success_rate > random.success_rate
    assert scripted.collision_rate <= 0.1


def test_summary_rates_add_up():
    summary = summarize(_results("random", 4, 1))
    assert summary.success_rate + summary.collision_rate + summary.timeout_rate == 1.0
    assert summary.episodes == 4

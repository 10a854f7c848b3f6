"""Reference policies and the evaluation loop: seeded, paired, and the scripted one works."""

from __future__ import annotations

from qrkit.config import preset
from qrkit.eval import evaluate, summarize
from qrkit.policies import RandomPolicy, ScriptedPolicy
from qrkit.seeding import episode_seed


def test_episode_seeds_are_stable_and_distinct():
    seeds = [episode_seed(0, k) for k in range(100)]
    assert len(set(seeds)) == 100
    assert seeds == [episode_seed(0, k) for k in range(100)]
    assert episode_seed(1, 0) != episode_seed(0, 0)


def test_evaluation_is_reproducible_and_paired():
    config = preset("small")
    first = evaluate(config, RandomPolicy, episodes=3, seed=5)
    again = evaluate(config, RandomPolicy, episodes=3, seed=5)
    assert first == again
    scripted = evaluate(config, ScriptedPolicy, episodes=3, seed=5)
    # Paired: the same worlds, so the same straight-line start–goal distances.
    assert [r.start_goal_distance for r in scripted] == [r.start_goal_distance for r in first]


def test_scripted_policy_beats_random_on_the_small_world():
    config = preset("small")
    scripted = summarize(evaluate(config, ScriptedPolicy, episodes=12, seed=0))
    random = summarize(evaluate(config, RandomPolicy, episodes=12, seed=0))
    assert scripted["success_rate"] >= 0.6
    assert scripted["success_rate"] > random["success_rate"]
    assert scripted["collision_rate"] <= 0.1


def test_summary_rates_add_up():
    results = evaluate(preset("small"), RandomPolicy, episodes=4, seed=1)
    summary = summarize(results)
    assert summary["success_rate"] + summary["collision_rate"] + summary["timeout_rate"] == 1.0
    assert summary["episodes"] == 4

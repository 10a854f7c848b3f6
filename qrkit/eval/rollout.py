"""Roll a policy out over seeded episodes and summarise the results."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from qrkit.config import SimConfig
from qrkit.policies import Policy
from qrkit.seeding import episode_seed
from qrkit.sim import NavEnv


@dataclass(frozen=True)
class EpisodeResult:
    index: int
    seed: int
    outcome: str
    steps: int
    episode_return: float
    path_length: float
    start_goal_distance: float

    def to_dict(self) -> dict:
        return asdict(self)


def run_episode(env: NavEnv, policy: Policy, seed: int, index: int = 0) -> EpisodeResult:
    """One episode of `policy` on the world of `seed`, to its end."""
    observation, _ = env.reset(seed=seed)
    policy.reset(seed)
    episode_return, info = 0.0, {}
    done = False
    while not done:
        observation, reward, terminated, truncated, info = env.step(policy.act(observation))
        episode_return += reward
        done = terminated or truncated
    return EpisodeResult(
        index=index,
        seed=seed,
        outcome=info["outcome"],
        steps=info["step"],
        episode_return=episode_return,
        path_length=info["path_length"],
        start_goal_distance=env.world.start_goal_distance,
    )


def evaluate(
    config: SimConfig,
    policy_factory: Callable[[SimConfig], Policy],
    episodes: int,
    seed: int,
    on_episode: Callable[[EpisodeResult], None] | None = None,
) -> list[EpisodeResult]:
    """Episodes 0..episodes-1 with seeds `episode_seed(seed, k)`: every policy sees the same worlds."""
    env = NavEnv(config)
    policy = policy_factory(config)
    results = []
    try:
        for index in range(episodes):
            result = run_episode(env, policy, episode_seed(seed, index), index)
            results.append(result)
            if on_episode is not None:
                on_episode(result)
    finally:
        env.close()
    return results


def summarize(results: list[EpisodeResult]) -> dict[str, float]:
    """Rates over all episodes; steps and path length over all and over successes."""
    if not results:
        raise ValueError("no episodes to summarise")
    outcomes = [r.outcome for r in results]
    successes = [r for r in results if r.outcome == "success"]
    return {
        "episodes": len(results),
        "success_rate": outcomes.count("success") / len(results),
        "collision_rate": outcomes.count("collision") / len(results),
        "timeout_rate": outcomes.count("timeout") / len(results),
        "mean_steps": float(np.mean([r.steps for r in results])),
        "mean_path_length": float(np.mean([r.path_length for r in results])),
        "mean_return": float(np.mean([r.episode_return for r in results])),
        "mean_success_path_length": float(np.mean([r.path_length for r in successes])) if successes else float("nan"),
    }

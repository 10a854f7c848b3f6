"""Roll policies out on the same seeded worlds, in parallel processes or here, identically either way.

Episode k of every policy runs on the world of `episode_seed(seed, k)` and each episode depends on
nothing else (stochastic policies reseed per episode), so results do not depend on the number of
workers or on the order episodes run in.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from qrkit.config import SimConfig
from qrkit.errors import QrkitError
from qrkit.log.recorder import DatasetAppender, EpisodeFile
from qrkit.parallel import pool_map
from qrkit.provenance import provenance
from qrkit.rollout.episodes import drive, open_recording, records_quantiles, start_episode
from qrkit.rollout.metrics import EpisodeResult, rounds_within
from qrkit.rollout.policies import BUILTIN_POLICIES, make_policy, policy_labels
from qrkit.seeding import episode_seed
from qrkit.sim import NavEnv


@dataclass
class PolicyEvaluation:
    spec: str
    """The policy as given: random, scripted, or a checkpoint / run folder."""
    description: dict[str, Any]
    episodes: int
    """How many of `results` are the evaluation episodes; the rest only extend the rounds run."""
    results: list[EpisodeResult] = field(default_factory=list)
    rounds: dict[str, int] | None = None

    @property
    def evaluated(self) -> list[EpisodeResult]:
        return self.results[:self.episodes]

    @property
    def steps_run(self) -> int:
        return sum(r.steps for r in self.results)


def evaluate(
    config: SimConfig,
    policies: list[str],
    episodes: int,
    seed: int,
    *,
    step_budget: int | None = None,
    workers: int = 1,
    record_dir: str | Path | None = None,
    overwrite: bool = False,
    on_episode: Callable[[str, EpisodeResult], None] | None = None,
) -> list[PolicyEvaluation]:
    """Episodes 0..episodes-1 of each policy, greedy where the policy is a checkpoint.

    With `step_budget`, each policy also drives episodes episodes, episodes+1, … until its rounds
    cover the budget (see `rounds_within`). With `record_dir`, the evaluation episodes of policy i go
    to the dataset `record_dir/<label i>` (`qrkit.rollout.policies.policy_labels`), with quantiles for
    agents; `overwrite` replaces datasets already there.
    """
    if len(set(policies)) != len(policies):
        raise QrkitError("each policy may be given once")
    probes = [make_policy(spec, config) for spec in policies]  # bad names and checkpoints fail here
    evaluations = [PolicyEvaluation(spec, probe.describe(), episodes) for spec, probe in zip(policies, probes)]
    job = _Job(config, tuple(policies), seed, episodes)
    datasets: list[DatasetAppender] = []
    if record_dir is not None:
        job.stamp = provenance()
        for label, spec, probe in zip(policy_labels(policies), policies, probes):
            datasets.append(open_recording(Path(record_dir) / label, config, probe,
                                           {"seed": seed, "policy": spec, "source": "qrkit eval"}, job.stamp,
                                           resume=False, overwrite=overwrite))
            job.record_roots.append(str(datasets[-1].root))
            job.record_quantiles.append(records_quantiles(probe))

    def run(items):
        for (index, _), (result, row) in zip(items, pool_map(
                _evaluate_one, items, workers=workers, initializer=_init_worker, initargs=(job,),
                cleanup=_close_worker)):
            evaluations[index].results.append(result)
            if row is not None:
                datasets[index].append(row)
            if on_episode is not None:
                on_episode(policies[index], result)

    try:
        run([(i, k) for i in range(len(policies)) for k in range(episodes)])
        while step_budget is not None:
            more = []
            for i, evaluation in enumerate(evaluations):
                missing = step_budget - evaluation.steps_run
                if missing > 0:  # guess from the steps per round so far; repeat until covered
                    per_round = max(evaluation.steps_run / len(evaluation.results), 1.0)
                    start = len(evaluation.results)
                    more += [(i, k) for k in range(start, start + math.ceil(missing / per_round) + 1)]
            if not more:
                break
            run(more)
    finally:
        for dataset in datasets:
            dataset.close()
    if step_budget is not None:
        for evaluation in evaluations:
            evaluation.rounds = rounds_within(evaluation.results, step_budget)
    return evaluations


@dataclass
class _Job:
    """What every worker needs to run any (policy, episode) item."""

    config: SimConfig
    specs: tuple[str, ...]
    seed: int
    episodes: int
    stamp: dict[str, str] | None = None
    record_roots: list[str] = field(default_factory=list)
    """Per policy: the dataset its evaluation episodes go to (empty: no recording)."""
    record_quantiles: list[bool] = field(default_factory=list)


_worker: dict[str, Any] = {}


def _init_worker(job: _Job) -> None:
    if not all(spec in BUILTIN_POLICIES for spec in job.specs):
        import torch

        # One thread everywhere: the same arithmetic, hence the same greedy actions, in any number
        # of processes (batch-1 inference gains nothing from more).
        _worker["threads"] = torch.get_num_threads()
        torch.set_num_threads(1)
    _worker.update(job=job, env=NavEnv(job.config), policies={})


def _close_worker() -> None:
    _worker.pop("env").close()
    if "threads" in _worker:
        import torch

        torch.set_num_threads(_worker["threads"])
    _worker.clear()


def _evaluate_one(item: tuple[int, int]) -> tuple[EpisodeResult, dict | None]:
    index, k = item
    job: _Job = _worker["job"]
    env, policies = _worker["env"], _worker["policies"]
    if index not in policies:
        policies[index] = make_policy(job.specs[index], job.config)
    policy = policies[index]
    seed_k = episode_seed(job.seed, k)
    observation = start_episode(env, policy, seed_k)
    log = None
    if job.record_roots and k < job.episodes:
        log = EpisodeFile(job.record_roots[index], k, seed_k, job.config, env.world, job.stamp,
                          quantiles=job.record_quantiles[index])
    result = drive(env, policy, observation, seed_k, k, log)
    return result, (log.close() if log is not None else None)

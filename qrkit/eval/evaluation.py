"""Roll policies out on the same seeded worlds, in parallel processes or here, identically either way.

Episode k of every policy runs on the world of `episode_seed(seed, k)` and each episode depends on
nothing else (stochastic policies reseed per episode), so results do not depend on the number of
workers or on the order episodes run in.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from qrkit.config import SimConfig
from qrkit.errors import QrkitError
from qrkit.log.recorder import DatasetAppender
from qrkit.parallel import pool_map
from qrkit.provenance import provenance
from qrkit.rollout import worker
from qrkit.rollout.episodes import open_recording
from qrkit.rollout.metrics import EpisodeResult, Rounds, rounds_within
from qrkit.rollout.policies import Policy, as_policy, policy_labels, policy_name


@dataclass
class PolicyEvaluation:
    spec: str
    """The policy as given: random, scripted, or a checkpoint / run folder."""
    description: dict[str, Any]
    episodes: int
    """How many of `results` are the evaluation episodes; the rest only extend the rounds run."""
    results: list[EpisodeResult] = field(default_factory=list)
    rounds: Rounds | None = None

    @property
    def evaluated(self) -> list[EpisodeResult]:
        return self.results[:self.episodes]

    @property
    def steps_run(self) -> int:
        return sum(r.steps for r in self.results)


MAX_REPORT_POSES = 2_000_000
"""The most poses an evaluation may put in its report (policies × episodes × (episode.max_steps + 1) at worst):
a pose takes about 110 bytes of the indented JSON qrkit writes, and 2 million stay within the 256 MiB that
`qrkit.eval.report.read_report` reads back."""


def check_report_size(config: SimConfig, policies: int, episodes: int) -> None:
    """Raise QrkitError, before anything runs, for an evaluation whose report could outgrow `MAX_REPORT_POSES`."""
    poses = config.episode.max_steps + 1
    if policies * episodes * poses > MAX_REPORT_POSES:
        most = max(MAX_REPORT_POSES // (policies * poses), 1)
        raise QrkitError(f"{episodes} episodes of {policies} policies: their report would hold up to "
                         f"{policies * episodes * poses} poses (at most {MAX_REPORT_POSES}, the paths qrkit reads "
                         f"back); give at most {most} episodes on this task")


def evaluate(
    config: SimConfig,
    policies: Sequence[str | Policy],
    episodes: int,
    seed: int,
    *,
    step_budget: int | None = None,
    workers: int = 1,
    record_dir: str | Path | None = None,
    overwrite: bool = False,
    epsilon: float = 0.0,
    on_episode: Callable[[str, EpisodeResult], None] | None = None,
) -> list[PolicyEvaluation]:
    """Episodes 0..episodes-1 of each policy; a trained agent (a checkpoint) acts ε-greedily with `epsilon`
    (0: greedy), its random actions drawn from a stream seeded by each episode's seed. A policy is a name (random,
    scripted), a checkpoint or run folder, or an object of the `qrkit.rollout.policies.Policy` protocol, which
    acts as it always does (in worker processes, a pickled copy of it).

    With `step_budget`, each policy also drives episodes episodes, episodes+1, … until its rounds
    cover the budget (see `rounds_within`). With `record_dir`, the evaluation episodes of policy i go
    to the dataset `record_dir/<label i>` (`qrkit.rollout.policies.policy_labels`), with quantiles for
    agents; `overwrite` replaces datasets already there.
    """
    if len(set(policies)) != len(policies):
        raise QrkitError("each policy may be given once")
    check_report_size(config, len(policies), episodes)
    if not 0 <= epsilon <= 1:
        raise QrkitError(f"the evaluation's epsilon must be in [0, 1], got {epsilon}")
    probes = [as_policy(spec, config, epsilon) for spec in policies]  # bad names and checkpoints fail here
    evaluations = [PolicyEvaluation(policy_name(spec), probe.describe(), episodes)
                   for spec, probe in zip(policies, probes)]
    datasets: list[DatasetAppender] = []
    recordings: list[worker.Recording] = []
    if record_dir is not None:
        stamp = provenance()
        for label, spec, probe in zip(policy_labels(policies), policies, probes):
            datasets.append(open_recording(Path(record_dir) / label, config, probe,
                                           {"seed": seed, "policy": policy_name(spec), "source": "qrkit eval"},
                                           stamp,
                                           resume=False, overwrite=overwrite))
            recordings.append(worker.Recording(str(datasets[-1].root), stamp, probe.distributional))
    one = functools.partial(_evaluate_one, seed, episodes, tuple(recordings))

    items = [(i, k) for i in range(len(policies)) for k in range(episodes)]
    try:
        while items:  # the evaluation episodes, then rounds until each policy's cover the step budget
            for (index, _), (result, row) in zip(items, pool_map(
                    one, items, workers=workers, initializer=worker.start, initargs=(config, tuple(policies), epsilon),
                    cleanup=worker.stop)):
                evaluations[index].results.append(result)
                if row is not None:
                    datasets[index].append(row)
                if on_episode is not None:
                    on_episode(evaluations[index].spec, result)
            items = _more_rounds(evaluations, step_budget)
    finally:
        for dataset in datasets:
            dataset.close()
    if step_budget is not None:
        for evaluation in evaluations:
            evaluation.rounds = rounds_within(evaluation.results, step_budget)
    return evaluations


def _more_rounds(evaluations: list[PolicyEvaluation], step_budget: int | None) -> list[tuple[int, int]]:
    """The next (policy, episode) items of the rounds run: for each policy short of `step_budget`, as many
    episodes as its steps per round so far say it needs, and one more (repeated until covered)."""
    more: list[tuple[int, int]] = []
    for i, evaluation in enumerate(evaluations):
        missing = 0 if step_budget is None else step_budget - evaluation.steps_run
        if missing > 0:
            per_round = max(evaluation.steps_run / len(evaluation.results), 1.0)
            start = len(evaluation.results)
            more += [(i, k) for k in range(start, start + math.ceil(missing / per_round) + 1)]
    return more


def _evaluate_one(seed: int, episodes: int, recordings: tuple[worker.Recording, ...],
                  item: tuple[int, int]) -> tuple[EpisodeResult, dict | None]:
    """Item (policy i, episode k); only the evaluation episodes are recorded, not the rounds run's."""
    index, k = item
    return worker.drive_episode(index, k, seed, recordings[index] if recordings and k < episodes else None)

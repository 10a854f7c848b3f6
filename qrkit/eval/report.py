"""The evaluation report: per-episode results, aggregates, comparisons and provenance, typed and as JSON.

docs/eval-report.md is the format's reference; `REPORT_FORMAT` marks the file so that `qrkit view`
and other tools can tell it from other JSON. `EvalReport` is the report as the library hands it around;
`read_report` parses a file into it with the strict typed parser, so a field that is not what the format says
is one line naming it, and a report written before a field existed reads that field as its default.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from qrkit.config import SimConfig
from qrkit.errors import ConfigError, QrkitError, check_format
from qrkit.eval.compare import CONFIDENCE, RESAMPLES, MetricComparison, compare
from qrkit.eval.evaluation import PolicyEvaluation
from qrkit.eval.metrics import BY_NAME, Aggregate, summarize
from qrkit.files import parse_json, read_regular, write_atomically
from qrkit.kernels import machine
from qrkit.provenance import provenance
from qrkit.rollout.metrics import pace
from qrkit.seeding import episode_seed
from qrkit.sim.world import seeded_world
from qrkit.typed import KEY, parse_dataclass, plain

REPORT_FORMAT = "qrkit-eval-report"
REPORT_VERSION = 1
MAX_REPORT_BYTES = 1 << 28  # 256 MiB: a bound on what is read, well above the reports qrkit writes


class ReportError(QrkitError):
    """An eval report cannot be read."""


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode of one policy (`EpisodeResult.to_dict()` as written)."""

    episode: int
    seed: int
    outcome: str
    success: bool
    steps: int
    episode_return: float = field(metadata={KEY: "return"})
    path_length: float
    straight_line_distance: float
    shortest_path_length: float
    avoidance_path: float
    spl: float
    path: Any
    """Poses [x, y, yaw] after reset and after each step. Kept as read: a report may hold 2·10^6 of them, which
    the parser would check number by number for seconds; `qrkit view` checks them as the array it draws."""
    loop: bool | None = None
    """None in a report from before loops were counted."""

    @property
    def pace(self) -> float:
        """Metres per step, from what every report holds (no field: reports from before it have it too)."""
        return pace(self.path_length, self.steps)


@dataclass(frozen=True)
class ReportWorld:
    episode: int
    seed: int
    world: dict[str, Any]
    """`World.to_dict()`, read back by `World.from_dict` where it is drawn."""


@dataclass(frozen=True)
class Bootstrap:
    resamples: int
    seed: int
    confidence: float


@dataclass(frozen=True)
class Comparison:
    baseline: str
    policy: str
    metrics: dict[str, MetricComparison]
    """By metric name (`qrkit.eval.metrics.COMPARED`; rounds and goals only with a step budget)."""


@dataclass(frozen=True)
class EvalReport:
    format: str
    format_version: int
    provenance: dict[str, Any]
    config: dict[str, Any]
    """The SimConfig every policy ran on, as `SimConfig.to_dict()` wrote it (`stored_sim_config` reads it)."""
    seed: int
    episodes: int
    step_budget: int | None
    bootstrap: Bootstrap
    policies: list[dict[str, Any]]
    """{"name": …, "kind": …, …}: what each policy is (a checkpoint adds its file, hash, step)."""
    worlds: list[ReportWorld]
    per_episode: dict[str, list[EpisodeRecord]]
    aggregate: dict[str, Aggregate]
    comparison: list[Comparison]
    epsilon: float = 0.0
    """The protocol: trained agents ε-greedy (0: greedy; a report from before it existed evaluated greedily)."""

    @property
    def names(self) -> list[str]:
        """The policies' names in report order, the baseline first (`check` makes each a string)."""
        return [policy["name"] for policy in self.policies]

    def check(self) -> None:
        """Raise ValueError where a value is one no evaluation writes, or the parts do not fit together."""
        for i, policy in enumerate(self.policies):
            if not isinstance(policy.get("name"), str):
                raise ValueError(f"policies[{i}].name: missing, or not a string")
        names = self.names
        if len(set(names)) != len(names) or not names:
            raise ValueError("policies: none, or a name given twice")
        if sorted(names) != sorted(self.per_episode) or sorted(names) != sorted(self.aggregate):
            raise ValueError("policies, per_episode and aggregate name different policies")
        if self.episodes < 1 or (self.step_budget is not None and self.step_budget < 1):
            raise ValueError(f"episodes {self.episodes} or step_budget {self.step_budget}: must be at least 1")
        if not 0 <= self.epsilon <= 1:
            raise ValueError(f"epsilon {self.epsilon:g} is not a probability")
        if self.bootstrap.resamples < 1 or not 0 < self.bootstrap.confidence < 1:
            raise ValueError("bootstrap: resamples must be at least 1 and confidence in (0, 1)")
        for name in names:
            self._check_policy(name)
        for i, comparison in enumerate(self.comparison):
            if comparison.baseline != names[0] or comparison.policy not in names[1:]:
                raise ValueError(f"comparison[{i}]: not a policy of this report against its first")
            for metric, entry in comparison.metrics.items():
                if entry.statistic not in ("relative", "difference") or entry.paired < 0 or (
                        entry.ci95 is not None and entry.ci95[0] > entry.ci95[1]):
                    raise ValueError(f"comparison[{i}].metrics.{metric}: not a paired comparison qrkit writes")

    def _check_policy(self, name: str) -> None:
        aggregate, episodes = self.aggregate[name], self.per_episode[name]
        try:
            aggregate.check()
        except ValueError as exc:
            raise ValueError(f"aggregate.{name}: {exc}") from None
        if len(episodes) != self.episodes or aggregate.episodes != self.episodes:
            raise ValueError(f"per_episode.{name}: {len(episodes)} episodes, aggregate.{name}.episodes "
                             f"{aggregate.episodes}, not the report's {self.episodes}")
        if [e.episode for e in episodes] != list(range(self.episodes)):
            raise ValueError(f"per_episode.{name}: not episodes 0 to {self.episodes - 1} in order")
        for e in episodes:  # what the pace and the lengths are taken from
            if e.steps < 0 or e.path_length < 0 or e.straight_line_distance < 0:
                raise ValueError(f"per_episode.{name}[{e.episode}]: a negative step count or length")
        if sum(e.success for e in episodes) != aggregate.successes:
            raise ValueError(f"aggregate.{name}.successes: {aggregate.successes}, not the successes of per_episode")
        if (aggregate.rounds is None) != (self.step_budget is None):
            raise ValueError(f"aggregate.{name}.rounds: given without a step budget, or missing with one")
        if aggregate.rounds is not None and aggregate.rounds.step_budget != self.step_budget:
            raise ValueError(f"aggregate.{name}.rounds.step_budget: {aggregate.rounds.step_budget}, not the "
                             f"report's {self.step_budget}")


def build_report(config: SimConfig, evaluations: list[PolicyEvaluation], *, seed: int,
                 step_budget: int | None, epsilon: float = 0.0, resamples: int = RESAMPLES) -> EvalReport:
    baseline = evaluations[0]
    worlds = max(len(e.results) for e in evaluations)
    return EvalReport(
        format=REPORT_FORMAT,
        format_version=REPORT_VERSION,
        # checkpoints run on torch, with the kernels the machine chose
        provenance={**provenance(), "torch_version": metadata.version("torch"), "machine": machine()},
        config=config.to_dict(),
        seed=seed,
        episodes=baseline.episodes,
        step_budget=step_budget,
        epsilon=epsilon,  # trained agents ε-greedy (0: greedy); built-in policies as they are
        bootstrap=Bootstrap(resamples, seed, CONFIDENCE),
        policies=[{"name": e.spec, **e.description} for e in evaluations],
        worlds=[ReportWorld(k, episode_seed(seed, k), seeded_world(config.world, episode_seed(seed, k)).to_dict())
                for k in range(worlds)],
        # what to_dict writes, read as any report is: the writer and the reader cannot drift apart
        per_episode={e.spec: [parse_dataclass(EpisodeRecord, r.to_dict()) for r in e.evaluated] for e in evaluations},
        aggregate={e.spec: summarize(e.evaluated, e.rounds) for e in evaluations},
        comparison=[
            Comparison(baseline.spec, other.spec, compare(
                baseline.evaluated, other.evaluated, step_budget=step_budget, baseline_rounds=baseline.results,
                policy_rounds=other.results, resamples=resamples, seed=seed))
            for other in evaluations[1:]
        ],
    )


def write_report(path: str | Path, report: EvalReport) -> None:
    """Replaces `path` atomically: a reader (or a sweep deciding whether a cell is done) never sees half."""
    text = json.dumps(_finite(plain(report)), indent=2, sort_keys=True, allow_nan=False)
    write_atomically(Path(path), (text + "\n").encode())


def read_report(path: str | Path, *, inside: Path | None = None) -> EvalReport:
    """The report at `path` (within the folder `inside`, when given), checked field by field."""
    path = Path(path)
    return report_from_bytes(read_regular(path, limit=MAX_REPORT_BYTES, error=ReportError, inside=inside), path)


def report_from_bytes(data: bytes, path: Path) -> EvalReport:
    """The report in `data`, read from `path`, checked as `read_report` checks a file."""
    parsed = parse_json(data, path, what="eval report", error=ReportError)
    check_format(parsed, path, "eval report", REPORT_FORMAT, REPORT_VERSION, ReportError)
    return parse_report(parsed, path)


def parse_report(data: Any, source: Path) -> EvalReport:
    try:
        report: EvalReport = parse_dataclass(EvalReport, data)
        report.check()
    except (ConfigError, ValueError) as exc:
        raise ReportError(f"{source}: not an eval report qrkit reads ({exc}; see docs/eval-report.md)") from None
    return _with_pace(report)


def _with_pace(report: EvalReport) -> EvalReport:
    """A report from before the pace was aggregated, with it taken from its episodes as `summarize` takes it, so
    that a sweep's older cells report it beside newer ones."""
    aggregate = dict(report.aggregate)
    for name, episodes in report.per_episode.items():
        paces = [BY_NAME["pace"].value(e) for e in episodes if e.success]
        if aggregate[name].mean_pace is None and paces:
            with np.errstate(over="ignore"):  # a stranger's 1e308 m: no pace, as a mean over nothing has none
                mean = float(np.mean(paces))
            aggregate[name] = replace(aggregate[name], mean_pace=mean if math.isfinite(mean) else None)
    return replace(report, aggregate=aggregate)


def _finite(value: Any) -> Any:
    """NaN and infinities → None: JSON has no such numbers."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(item) for item in value]
    return value

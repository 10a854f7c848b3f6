"""A sweep's results across training seeds: per-algorithm aggregates, comparisons, learning curves.

Built from the sweep folder's files alone (spec.json, each cell's eval.json and curve.json), so a
committed sweep without its checkpoints reports the same numbers. The same folder gives the same
report, byte for byte: the bootstraps are seeded with the evaluation seed. docs/sweeps.md describes
the statistics and the JSON's fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qrkit.errors import QrkitError
from qrkit.eval.metrics import IN_SWEEP, Metric
from qrkit.eval.report import Bootstrap, EvalReport, ReportError, read_report
from qrkit.sweep import stats
from qrkit.sweep.cell import CURVE, EVAL, cell_dir, check_cell_report, read_curve
from qrkit.sweep.runner import read_spec
from qrkit.sweep.spec import Cell, EvalSpec, SweepSpec

SWEEP_REPORT_FORMAT = "qrkit-sweep-report"
SWEEP_REPORT_VERSION = 1
CURVE_METRICS = ("success_rate", "mean_path_length")
"""The aggregate fields a learning curve follows."""


@dataclass(frozen=True)
class Estimate:
    """One metric across training seeds: each seed's value (None where undefined, e.g. no success), and the
    mean and IQM over the seeds that have one, each with its bootstrap interval (None with fewer than 2)."""

    per_seed: dict[str, float | None]
    seeds: int
    mean: float | None
    mean_ci95: tuple[float, float] | None
    iqm: float | None
    iqm_ci95: tuple[float, float] | None


@dataclass(frozen=True)
class SeedComparison(Estimate):
    """An algorithm against the baseline on one metric: the estimates are of the paired per-seed differences."""

    probability_of_improvement: float | None
    probability_of_improvement_ci95: tuple[float, float] | None
    paired: str
    """"difference" (algorithm − baseline, same seed) or "relative" (algorithm / baseline − 1)."""
    seeds_better: int
    seeds_worse: int


@dataclass(frozen=True)
class SweepComparison:
    algorithm: str
    baseline: str
    metrics: dict[str, SeedComparison]


@dataclass(frozen=True)
class CurvePoint:
    step: int
    success_rate: Estimate
    mean_path_length: Estimate


@dataclass(frozen=True)
class SweepReport:
    algorithms: list[str]
    seeds: list[int]
    finished: dict[str, list[int]]
    """Per algorithm, the seeds whose cells are finished."""
    steps: dict[str, int]
    eval: EvalSpec
    bootstrap: Bootstrap
    per_algorithm: dict[str, dict[str, Estimate]]
    """Algorithm → metric name (`qrkit.eval.metrics.IN_SWEEP`) → its estimate over seeds."""
    comparisons: list[SweepComparison]
    baselines: dict[str, dict[str, float | None]] | None
    """The spec's built-in baselines' own values, by metric name."""
    curves: dict[str, list[CurvePoint]] | None
    threads: dict[str, int] = field(default_factory=dict)
    """The finished cells that trained on more than one torch thread (name → threads): another run than the
    same seed on one (`docs/sweeps.md`, "Threads")."""
    format: str = SWEEP_REPORT_FORMAT
    format_version: int = SWEEP_REPORT_VERSION


def sweep_metrics(evaluation: EvalSpec) -> list[Metric]:
    """The metrics a sweep reports: rounds only with a step budget."""
    return [m for m in IN_SWEEP if m.over != "rounds" or evaluation.step_budget is not None]


def sweep_report(root: str | Path) -> SweepReport:
    root = Path(root)
    spec = read_spec(root)
    algorithms, seeds = spec.names, spec.seeds
    resamples, seed = stats.RESAMPLES, spec.eval.seed
    read = {(name, k): _eval_report(root, Cell(name, k), spec) for name in algorithms for k in seeds}
    reports = {cell: report for cell, report in read.items() if report is not None}  # the finished cells'
    finished = {name: [k for k in seeds if (name, k) in reports] for name in algorithms}
    metrics = sweep_metrics(spec.eval)
    per_algorithm = {}
    for name in algorithms:
        per_algorithm[name] = {m.name: _aggregate({k: m.of(reports[name, k].aggregate[name]) for k in finished[name]},
                                                  resamples, seed) for m in metrics}
    baseline = algorithms[0]
    comparisons = []
    for name in algorithms[1:]:
        common = [k for k in seeds if k in finished[name] and k in finished[baseline]]
        comparisons.append(SweepComparison(name, baseline, {
            m.name: _compare(m, name, baseline, common, reports, per_algorithm, resamples, seed) for m in metrics}))
    baselines = _eval_report(root, Cell(None, None), spec) if spec.eval.baselines else None
    return SweepReport(
        algorithms=algorithms, seeds=seeds, finished=finished,
        steps={name: spec.algorithms[name]["steps"] for name in algorithms},
        eval=spec.eval, bootstrap=Bootstrap(resamples, seed, stats.CONFIDENCE),
        per_algorithm=per_algorithm, comparisons=comparisons,
        baselines=None if baselines is None else {b: {m.name: m.of(baselines.aggregate[b]) for m in metrics}
                                                   for b in spec.eval.baselines},
        curves=_curves(root, spec, finished, resamples, seed) if spec.curve is not None else None,
        threads={cell.name: n for cell in (Cell(name, k) for name, k in reports) if (n := spec.threads_for(cell)) > 1},
    )


def _eval_report(root: Path, cell: Cell, spec: SweepSpec) -> EvalReport | None:
    """The cell's eval report, None while the cell is unfinished; one that does not hold what this
    sweep's evaluation would have written is an error, named in one line."""
    path = cell_dir(root, cell) / EVAL
    if not path.exists():
        return None
    try:
        report = read_report(path, inside=root)
    except ReportError as exc:
        raise QrkitError(str(exc)) from None
    check_cell_report(report, spec, cell, path)
    return report


def _aggregate(values: dict[int, float | None], resamples: int, seed: int) -> Estimate:
    """Per-seed values, and mean and IQM with intervals over the seeds where the value is defined."""
    defined = np.array([v for v in values.values() if v is not None], dtype=np.float64)
    return Estimate({str(k): v for k, v in values.items()}, len(defined), **_estimates(defined, resamples, seed))


def _estimates(values: np.ndarray, resamples: int, seed: int) -> dict[str, Any]:
    """Mean and IQM of `values`, each with its bootstrap interval over seeds (None without values)."""
    entry: dict[str, Any] = {}
    for kind, function in stats.AGGREGATES.items():
        entry[kind] = float(function(values)) if len(values) else None
        entry[f"{kind}_ci95"] = (None if not len(values) else
                                 stats.bootstrap_interval(values, function, resamples=resamples, seed=seed))
    return entry


def _compare(metric: Metric, name: str, baseline: str, common: list[int], reports: dict[tuple[str, int], EvalReport],
             per_algorithm: dict[str, dict[str, Estimate]], resamples: int, seed: int) -> SeedComparison:
    """Probability of improvement over the seeds, and the paired per-seed differences."""
    sign = 1.0 if metric.higher_is_better else -1.0  # "improvement" is a shorter route, more rounds

    def defined(algorithm: str) -> np.ndarray:
        values = per_algorithm[algorithm][metric.name].per_seed.values()
        return sign * np.array([v for v in values if v is not None], dtype=np.float64)

    x, y = defined(name), defined(baseline)
    improvement = float(stats.probability_of_improvement(x, y)) if len(x) and len(y) else None
    differences = {str(k): _paired(metric, reports[name, k], name, reports[baseline, k], baseline) for k in common}
    values = np.array([v for v in differences.values() if v is not None], dtype=np.float64)
    assert metric.paired is not None  # a compared metric
    return SeedComparison(
        per_seed=differences, seeds=len(values), **_estimates(values, resamples, seed),
        probability_of_improvement=improvement,
        probability_of_improvement_ci95=stats.improvement_interval(x, y, resamples=resamples, seed=seed),
        paired=metric.paired, seeds_better=int((sign * values > 0).sum()), seeds_worse=int((sign * values < 0).sum()))


def _paired(metric: Metric, report: EvalReport, name: str, base_report: EvalReport, baseline: str) -> float | None:
    """One seed's difference, algorithm against baseline. A metric over successes (route, avoidance path) compares
    the worlds both reached (the paper's paired reading); the others compare the whole evaluation."""
    if metric.over == "successes":
        episodes = zip(base_report.per_episode[baseline], report.per_episode[name])
        pairs = [(metric.value(b), metric.value(p)) for b, p in episodes if b.success and p.success]
        if not pairs:
            return None
        b, p = np.array(pairs, dtype=np.float64).T
        with np.errstate(over="ignore"):
            return _finite(p.mean() / b.mean() - 1) if b.mean() != 0 else None
    base, value = metric.of(base_report.aggregate[baseline]), metric.of(report.aggregate[name])
    if base is None or value is None:
        return None
    if metric.paired == "difference":
        return value - base
    return _finite(value / base - 1) if base != 0 else None


def _finite(value: float) -> float | None:
    """A ratio that overflowed (a baseline mean of 5e-324 m) has no value, as a mean over nothing has none."""
    return float(value) if np.isfinite(value) else None


def _curves(root: Path, spec: SweepSpec, finished: dict[str, list[int]], resamples: int,
            seed: int) -> dict[str, list[CurvePoint]]:
    """Per algorithm and evaluated step: the IQM and its interval over the seeds that have the point."""
    curves = {}
    for name in spec.algorithms:
        points: dict[int, dict[int, dict[str, Any]]] = {}
        for k in finished[name]:
            path = cell_dir(root, Cell(name, k)) / CURVE
            for point in read_curve(path, root)["points"] if path.exists() else []:
                points.setdefault(point["step"], {})[k] = point
        curves[name] = [
            CurvePoint(step, **{metric: _aggregate({k: p.get(metric) for k, p in sorted(by_seed.items())},
                                                   resamples, seed) for metric in CURVE_METRICS})
            for step, by_seed in sorted(points.items())]
    return curves

"""A sweep's results across training seeds: per-algorithm aggregates, comparisons, learning curves.

Built from the sweep folder's files alone (spec.json, each cell's eval.json and curve.json), so a
committed sweep without its checkpoints reports the same numbers. The same folder gives the same
report, byte for byte: the bootstraps are seeded with the evaluation seed. docs/sweeps.md describes
every field.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from qrkit.errors import QrkitError, check_format
from qrkit.eval.report import REPORT_FORMAT, REPORT_VERSION
from qrkit.sweep import stats
from qrkit.sweep.cell import CURVE, EVAL, cell_dir, read_curve, read_json
from qrkit.sweep.runner import read_spec
from qrkit.sweep.spec import Cell

SWEEP_REPORT_FORMAT = "qrkit-sweep-report"
SWEEP_REPORT_VERSION = 1


@dataclass(frozen=True)
class SweepMetric:
    name: str
    label: str
    higher_is_better: bool
    paired: str
    """"difference" (algorithm − baseline, same seed) or "relative" (algorithm / baseline − 1)."""
    value: Callable[[dict[str, Any]], float | None]
    """The seed's value from its eval report's aggregate (None when undefined, e.g. no success)."""


def _rounds(aggregate: dict[str, Any]) -> float | None:
    return None if aggregate.get("rounds") is None else float(aggregate["rounds"]["rounds"])


METRICS = (
    SweepMetric("success_rate", "success rate", True, "difference", lambda a: a["success_rate"]),
    SweepMetric("route_length", "route length (m)", False, "relative", lambda a: a["mean_path_length"]),
    SweepMetric("avoidance_path", "obstacle-avoidance path (m)", False, "relative", lambda a: a["mean_avoidance_path"]),
    SweepMetric("spl", "SPL", True, "difference", lambda a: a["spl"]),
    SweepMetric("rounds", "rounds within the step budget", True, "relative", _rounds),
)
CURVE_METRICS = ("success_rate", "mean_path_length")


def sweep_report(root: str | Path) -> dict[str, Any]:
    root = Path(root)
    spec = read_spec(root)
    algorithms, seeds = list(spec["algorithms"]), spec["seeds"]
    resamples, seed = stats.RESAMPLES, spec["eval"]["seed"]
    read = {(name, k): _eval_report(root, Cell(name, k), spec) for name in algorithms for k in seeds}
    reports = {cell: report for cell, report in read.items() if report is not None}  # the finished cells'
    finished = {name: [k for k in seeds if (name, k) in reports] for name in algorithms}
    metrics = [m for m in METRICS if m.name != "rounds" or spec["eval"]["step_budget"] is not None]
    per_algorithm = {}
    for name in algorithms:
        per_algorithm[name] = {m.name: _aggregate({k: m.value(reports[name, k]["aggregate"][name])
                                                   for k in finished[name]}, resamples, seed) for m in metrics}
    baseline = algorithms[0]
    comparisons = []
    for name in algorithms[1:]:
        common = [k for k in seeds if k in finished[name] and k in finished[baseline]]
        comparisons.append({"algorithm": name, "baseline": baseline, "metrics": {
            m.name: _compare(m, name, baseline, common, reports, per_algorithm, resamples, seed) for m in metrics}})
    baselines = _eval_report(root, Cell(None, None), spec) if spec["eval"]["baselines"] else None
    return {
        "format": SWEEP_REPORT_FORMAT, "format_version": SWEEP_REPORT_VERSION,
        "algorithms": algorithms, "seeds": seeds, "finished": finished,
        "steps": {name: spec["algorithms"][name]["steps"] for name in algorithms},
        "eval": spec["eval"], "bootstrap": {"resamples": resamples, "seed": seed, "confidence": stats.CONFIDENCE},
        "per_algorithm": per_algorithm, "comparisons": comparisons,
        "baselines": None if baselines is None else {b: {m.name: m.value(baselines["aggregate"][b]) for m in metrics}
                                                      for b in spec["eval"]["baselines"]},
        "curves": _curves(root, spec, finished, resamples, seed) if spec["curve"] is not None else None,
    }


def _eval_report(root: Path, cell: Cell, spec: dict[str, Any]) -> dict[str, Any] | None:
    """The cell's eval report, None while the cell is unfinished; one that does not hold what this
    sweep's evaluation would have written is an error, named in one line."""
    path = cell_dir(root, cell) / EVAL
    if not path.exists():
        return None
    report = read_json(path, "eval report", root)
    check_format(report, path, "eval report", REPORT_FORMAT, REPORT_VERSION, QrkitError)
    evaluation = spec["eval"]
    names = evaluation["baselines"] if cell.algorithm is None else [cell.algorithm]
    try:
        if (report.get("seed"), report.get("episodes"), report.get("step_budget")) != (
                evaluation["seed"], evaluation["episodes"], evaluation["step_budget"]):
            raise ValueError("another evaluation's report (seed, episodes or step budget differ)")
        for name in names:
            aggregate, episodes = report["aggregate"][name], report["per_episode"][name]
            for key in ("success_rate", "spl", "mean_path_length", "mean_avoidance_path"):
                _number(aggregate[key], optional=key.startswith("mean_"))
            if not (0 <= aggregate["success_rate"] <= 1 and 0 <= aggregate["spl"] <= 1):
                raise ValueError(f"{name}: a success rate or SPL outside [0, 1]")
            if evaluation["step_budget"] is not None:
                _number(aggregate["rounds"]["rounds"])
            if not isinstance(episodes, list) or len(episodes) != evaluation["episodes"]:
                raise ValueError(f"{name}: not {evaluation['episodes']} episodes")
            for episode in episodes:
                if not isinstance(episode["success"], bool):
                    raise ValueError("an episode without a success flag")
                _number(episode["path_length"])
                _number(episode["avoidance_path"])
    except (KeyError, TypeError, ValueError) as exc:
        raise QrkitError(f"{path}: not this sweep's eval report ({exc})") from None
    return report


def _number(value: Any, optional: bool = False) -> None:
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{value!r} is not a number")


def _aggregate(values: dict[int, float | None], resamples: int, seed: int) -> dict[str, Any]:
    """Per-seed values, and mean and IQM with intervals over the seeds where the value is defined."""
    defined = np.array([v for v in values.values() if v is not None], dtype=np.float64)
    return {"per_seed": {str(k): v for k, v in values.items()}, "seeds": len(defined),
            **_estimates(defined, resamples, seed)}


def _estimates(values: np.ndarray, resamples: int, seed: int) -> dict[str, Any]:
    """Mean and IQM of `values`, each with its bootstrap interval over seeds (None without values)."""
    entry: dict[str, Any] = {}
    for kind, function in stats.AGGREGATES.items():
        entry[kind] = float(function(values)) if len(values) else None
        entry[f"{kind}_ci95"] = (None if not len(values) else
                                 _list(stats.bootstrap_interval(values, function, resamples=resamples, seed=seed)))
    return entry


def _compare(metric: SweepMetric, name: str, baseline: str, common: list[int],
             reports: dict[tuple[str, int], dict[str, Any]], per_algorithm: dict[str, dict[str, dict[str, Any]]],
             resamples: int, seed: int) -> dict[str, Any]:
    """Probability of improvement over the seeds, and the paired per-seed differences."""
    sign = 1.0 if metric.higher_is_better else -1.0  # "improvement" is a shorter route, more rounds

    def defined(algorithm: str) -> np.ndarray:
        values = per_algorithm[algorithm][metric.name]["per_seed"].values()
        return sign * np.array([v for v in values if v is not None], dtype=np.float64)

    x, y = defined(name), defined(baseline)
    improvement = float(stats.probability_of_improvement(x, y)) if len(x) and len(y) else None
    differences = {str(k): _paired(metric, reports[name, k], name, reports[baseline, k], baseline) for k in common}
    values = np.array([v for v in differences.values() if v is not None], dtype=np.float64)
    return {
        "probability_of_improvement": improvement,
        "probability_of_improvement_ci95": _list(stats.improvement_interval(x, y, resamples=resamples, seed=seed)),
        "paired": metric.paired, "per_seed": differences, "seeds": len(values),
        "seeds_better": int((sign * values > 0).sum()), "seeds_worse": int((sign * values < 0).sum()),
        **_estimates(values, resamples, seed),
    }


def _paired(metric: SweepMetric, report: dict[str, Any], name: str, base_report: dict[str, Any],
            baseline: str) -> float | None:
    """One seed's difference, algorithm against baseline. Route and avoidance path compare the worlds
    both reached (the paper's paired reading); success, SPL and rounds compare the whole evaluation."""
    if metric.name in ("route_length", "avoidance_path"):
        key = "path_length" if metric.name == "route_length" else "avoidance_path"
        pairs = [(b[key], p[key]) for b, p in zip(base_report["per_episode"][baseline], report["per_episode"][name])
                 if b["success"] and p["success"]]
        if not pairs:
            return None
        b, p = np.array(pairs, dtype=np.float64).T
        return float(p.mean() / b.mean() - 1) if b.mean() != 0 else None
    base, value = metric.value(base_report["aggregate"][baseline]), metric.value(report["aggregate"][name])
    if base is None or value is None:
        return None
    if metric.paired == "difference":
        return value - base
    return value / base - 1 if base != 0 else None


def _curves(root: Path, spec: dict[str, Any], finished: dict[str, list[int]], resamples: int,
            seed: int) -> dict[str, Any]:
    """Per algorithm and evaluated step: the IQM and its interval over the seeds that have the point."""
    curves = {}
    for name in spec["algorithms"]:
        points: dict[int, dict[int, dict[str, Any]]] = {}
        for k in finished[name]:
            path = cell_dir(root, Cell(name, k)) / CURVE
            for point in read_curve(path, root)["points"] if path.exists() else []:
                points.setdefault(point["step"], {})[k] = point
        curves[name] = [
            {"step": step, **{metric: _aggregate({k: p.get(metric) for k, p in sorted(by_seed.items())},
                                                 resamples, seed) for metric in CURVE_METRICS}}
            for step, by_seed in sorted(points.items())]
    return curves


def _list(interval: tuple[float, float] | None) -> list[float] | None:
    return None if interval is None else list(interval)

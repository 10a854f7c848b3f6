"""The evaluation report: per-episode results, aggregates, comparisons and provenance as JSON.

docs/eval-report.md is the format's reference; `REPORT_FORMAT` marks the file so that `qrkit view`
and other tools can tell it from other JSON.
"""

from __future__ import annotations

import json
import math
from importlib import metadata
from pathlib import Path
from typing import Any

from qrkit.config import SimConfig
from qrkit.errors import QrkitError, check_format
from qrkit.eval.compare import CONFIDENCE, RESAMPLES, compare
from qrkit.eval.evaluation import PolicyEvaluation
from qrkit.files import read_json, write_atomically
from qrkit.kernels import machine
from qrkit.provenance import provenance
from qrkit.rollout.metrics import summarize
from qrkit.seeding import episode_seed
from qrkit.sim.world import seeded_world

REPORT_FORMAT = "qrkit-eval-report"
REPORT_VERSION = 1
MAX_REPORT_BYTES = 1 << 28  # 256 MiB: a bound on what is read, well above the reports qrkit writes


class ReportError(QrkitError):
    """An eval report cannot be read."""


def build_report(config: SimConfig, evaluations: list[PolicyEvaluation], *, seed: int,
                 step_budget: int | None, epsilon: float = 0.0, resamples: int = RESAMPLES) -> dict[str, Any]:
    baseline = evaluations[0]
    worlds = max(len(e.results) for e in evaluations)
    return {
        "format": REPORT_FORMAT,
        "format_version": REPORT_VERSION,
        # checkpoints run on torch, with the kernels the machine chose
        "provenance": {**provenance(), "torch_version": metadata.version("torch"), "machine": machine()},
        "config": config.to_dict(),
        "seed": seed,
        "episodes": baseline.episodes,
        "step_budget": step_budget,
        "epsilon": epsilon,  # the protocol: trained agents ε-greedy (0: greedy); built-in policies as they are
        "bootstrap": {"resamples": resamples, "seed": seed, "confidence": CONFIDENCE},
        "policies": [{"name": e.spec, **e.description} for e in evaluations],
        "worlds": [{"episode": k, "seed": episode_seed(seed, k),
                    "world": seeded_world(config.world, episode_seed(seed, k)).to_dict()} for k in range(worlds)],
        "per_episode": {e.spec: [r.to_dict() for r in e.evaluated] for e in evaluations},
        "aggregate": {e.spec: {**summarize(e.evaluated), "rounds": e.rounds} for e in evaluations},
        "comparison": [
            {"baseline": baseline.spec, "policy": other.spec, "metrics": compare(
                baseline.evaluated, other.evaluated, step_budget=step_budget, baseline_rounds=baseline.results,
                policy_rounds=other.results, resamples=resamples, seed=seed)}
            for other in evaluations[1:]
        ],
    }


def write_report(path: str | Path, report: dict[str, Any]) -> None:
    """Replaces `path` atomically: a reader (or a sweep deciding whether a cell is done) never sees half."""
    text = json.dumps(_finite(report), indent=2, sort_keys=True, allow_nan=False)
    write_atomically(Path(path), (text + "\n").encode())


def read_report(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    report = read_json(path, limit=MAX_REPORT_BYTES, what="eval report", error=ReportError)
    check_format(report, path, "eval report", REPORT_FORMAT, REPORT_VERSION, ReportError)
    return report


def _finite(value: Any) -> Any:
    """NaN and infinities → None: JSON has no such numbers."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(item) for item in value]
    return value

"""A training run at a glance, from its folder alone: how far it got, how its episodes ended over
the run, and its latest loss, Q estimate against its bound, network health and ε (what `qrkit info RUN`
prints).

The folder may be a stranger's: the metrics are read a line at a time and only counts are kept,
and a row that is not one qrkit writes (a step that is not a count within the budget, an outcome
that is not a short name) is left out and counted, not trusted.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from qrkit.numbers import is_count
from qrkit.train.config import MAX_STEP_COUNT
from qrkit.train.run import RUN_CONFIG, MetricsRows, RunDir, RunError, read_settings

PARTS = 10
"""The run's budget is cut into this many equal stretches of steps for the outcome table."""
_OUTCOME = re.compile(r"[a-z_]{1,32}")  # success, collision, timeout, …
_LATEST = ("success_rate", "loss", "q_mean", "q_bound", "q_above_bound", "dead_units", "epsilon")
_SENSOR = re.compile(r"[a-z0-9_+]{1,32}")


@dataclass
class Stretch:
    """The episodes that ended within steps (start, end]."""

    start: int
    end: int
    outcomes: dict[str, int] = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return sum(self.outcomes.values())


@dataclass
class RunSummary:
    root: str
    step: int
    """The last step the run logged."""
    steps: int
    """The run's budget (its config's `steps`)."""
    checkpoint: str | None
    """The checkpoint `last` names, relative to the run folder."""
    checkpoint_present: bool
    outcomes: dict[str, int]
    """Every logged episode's outcome, counted."""
    stretches: list[Stretch]
    latest: dict[str, Any]
    """The last `train` row's step and whichever of success_rate, loss, q_mean, the instruments (q_bound,
    q_above_bound, dead_units, feature_norm: runs from before them lack them) and epsilon it holds as
    numbers; NaN (no update yet) is None."""
    skipped: int
    """Rows left out: not rows qrkit writes."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _number(value: Any) -> float | None:
    """A finite real as a float; anything else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        value = float(value)
    except OverflowError:
        return None
    return value if math.isfinite(value) else None


def summarise_run(root: str | Path) -> RunSummary:
    """The summary of the run folder `root`; a folder that is not a readable run raises RunError."""
    root = Path(root)
    steps = read_settings(root / RUN_CONFIG)["config"].get("steps")
    if not is_count(steps) or not 1 <= steps <= MAX_STEP_COUNT:
        raise RunError(f"{root / RUN_CONFIG}: no step budget (config.steps a count from 1 to {MAX_STEP_COUNT})")
    width = -(-steps // PARTS)
    stretches = [Stretch(start, min(start + width, steps)) for start in range(0, steps, width)]
    outcomes: Counter[str] = Counter()
    last_step, skipped, latest = 0, 0, {}
    rows = MetricsRows(root)
    for row in rows:
        step, kind = row["step"], row.get("kind")
        if not 0 <= step <= steps or kind not in ("episode", "train"):
            skipped += 1
            continue
        if kind == "episode":
            outcome = row.get("outcome")
            if not isinstance(outcome, str) or not _OUTCOME.fullmatch(outcome):
                skipped += 1
                continue
            outcomes[outcome] += 1
            stretch = stretches[max(step - 1, 0) // width].outcomes
            stretch[outcome] = stretch.get(outcome, 0) + 1
        else:
            latest = {"step": step} | {key: _number(row[key]) for key in _LATEST if key in row}
            norms = row.get("feature_norm")
            if isinstance(norms, dict) and len(norms) <= 8 and all(
                    isinstance(k, str) and _SENSOR.fullmatch(k) and _number(v) is not None for k, v in norms.items()):
                latest["feature_norm"] = {k: _number(v) for k, v in norms.items()}
        last_step = max(last_step, step)
    checkpoint = RunDir(root).last_checkpoint()
    return RunSummary(
        root=str(root), step=last_step, steps=steps,
        checkpoint=None if checkpoint is None else str(checkpoint.relative_to(root)),
        checkpoint_present=checkpoint is not None and not checkpoint.is_symlink() and checkpoint.is_file()
        and checkpoint.resolve().is_relative_to(root.resolve()),
        outcomes=dict(outcomes), stretches=[s for s in stretches if s.start < last_step], latest=latest,
        skipped=skipped + rows.skipped,
    )

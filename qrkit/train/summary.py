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
from qrkit.train.config import MAX_EVALUATIONS, MAX_STEP_COUNT
from qrkit.train.run import RUN_CONFIG, MetricsRows, RunDir, RunError, read_settings

PARTS = 10
"""The run's budget is cut into this many equal stretches of steps for the outcome table."""
_OUTCOME = re.compile(r"[a-z_]{1,32}")  # success, collision, timeout, …
_LATEST = ("success_rate", "loss", "q_mean", "q_bound", "q_above_bound", "dead_units", "epsilon")
_SENSOR = re.compile(r"[a-z0-9_+]{1,32}")
_EVALUATED = ("success_rate", "collision_rate", "timeout_rate", "loop_rate", "spl")
MAX_DATASETS_SHOWN = 64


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
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    """The run's evaluations on held-out worlds (rows of kind 'eval'), in order: step, episodes and the rates of
    `_EVALUATED` (loop_rate None where not counted)."""
    held_out: dict[str, Any] | None = None
    """The last row of signals on held-out logs (kind 'held_out'): step, transitions, td_error, action_agreement,
    initial_value; None for a run without --validation."""
    data: dict[str, Any] | None = None
    """What its --dataset logs held (`prefill.LoggedData`): datasets, episodes, transitions and those its replay
    kept; None for a run without logs, or one from before this was recorded."""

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
    settings = read_settings(root / RUN_CONFIG)
    steps = settings["config"].get("steps")
    if not is_count(steps) or not 1 <= steps <= MAX_STEP_COUNT:
        raise RunError(f"{root / RUN_CONFIG}: no step budget (config.steps a count from 1 to {MAX_STEP_COUNT})")
    width = -(-steps // PARTS)
    stretches = [Stretch(start, min(start + width, steps)) for start in range(0, steps, width)]
    outcomes: Counter[str] = Counter()
    last_step, skipped, latest = 0, 0, {}
    evaluations: list[dict[str, Any]] = []
    held_out: dict[str, Any] | None = None
    rows = MetricsRows(root)
    for row in rows:
        step, kind = row["step"], row.get("kind")
        if not 0 <= step <= steps or kind not in ("episode", "train", "eval", "held_out"):
            skipped += 1
            continue
        if kind == "held_out":
            signals = _held_out(row)
            skipped += signals is None
            held_out = signals or held_out
        elif kind == "eval":
            evaluation = _evaluation(row)
            if evaluation is None or len(evaluations) > MAX_EVALUATIONS:  # one per eval_every, and the last
                skipped += 1
            else:
                evaluations.append(evaluation)
        elif kind == "episode":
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
        skipped=skipped + rows.skipped, evaluations=evaluations, held_out=held_out,
        data=_data(settings.get("data")),
    )


def _evaluation(row: dict[str, Any]) -> dict[str, Any] | None:
    """An 'eval' row's step, episodes and rates, or None where one is not a rate or a count."""
    rates = {key: _number(row.get(key)) for key in _EVALUATED}
    episodes = row.get("episodes")
    if not is_count(episodes) or not all(v is None or 0 <= v <= 1 for v in rates.values()) or any(
            rates[key] is None for key in ("success_rate", "collision_rate", "timeout_rate")):
        return None
    return {"step": row["step"], "episodes": episodes, **rates}


def _held_out(row: dict[str, Any]) -> dict[str, Any] | None:
    """A 'held_out' row's signals, or None where they are not numbers (the agreement a share)."""
    signals = {key: _number(row.get(key)) for key in ("td_error", "action_agreement", "initial_value")}
    agreement = signals["action_agreement"]
    # a diverged network's TD error is not finite (None here), and still a row qrkit writes
    if (not is_count(row.get("transitions")) or isinstance(row.get("td_error"), bool)
            or not isinstance(row.get("td_error"), (int, float)) or agreement is None or not 0 <= agreement <= 1):
        return None
    return {"step": row["step"], "transitions": row["transitions"], **signals}


def _data(data: Any) -> dict[str, Any] | None:
    """config.json's record of the run's logs, or None where it is absent or not one qrkit writes."""
    counts = ("episodes", "transitions", "kept")
    if (not isinstance(data, dict) or not all(is_count(data.get(key)) for key in counts)
            or not isinstance(data.get("datasets"), list) or not all(isinstance(d, str) for d in data["datasets"])):
        return None
    names = data["datasets"]
    if not all(name.isprintable() for name in names):  # a stranger's newline or escape would forge lines
        return None
    return {"datasets": [name[:256] for name in names[:MAX_DATASETS_SHOWN]], "more_datasets":
            max(len(names) - MAX_DATASETS_SHOWN, 0), **{key: data[key] for key in counts}}

"""A training run at a glance, from its folder alone: how far it got, how its episodes ended over
the run, and its latest loss, Q estimate and ε (what `qrkit info RUN` prints)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from qrkit.train.run import RUN_CONFIG, RunDir, RunError, read_metrics, read_settings

PARTS = 10
"""The run's budget is cut into this many equal stretches of steps for the outcome table."""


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
    outcomes: dict[str, int]
    """Every logged episode's outcome, counted."""
    stretches: list[Stretch]
    latest: dict[str, Any]
    """The last `train` row: success_rate, loss, q_mean (runs from before it was logged lack it), ε."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def summarise_run(root: str | Path) -> RunSummary:
    """The summary of the run folder `root`; a folder that is not a readable run raises RunError."""
    root = Path(root)
    steps = read_settings(root / RUN_CONFIG)["config"].get("steps")
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
        raise RunError(f"{root / RUN_CONFIG}: no step budget (config.steps)")
    # A row whose step is not a count is not one qrkit wrote; it is left out rather than trusted.
    rows = [row for row in read_metrics(root) if isinstance(row["step"], int) and not isinstance(row["step"], bool)]
    last_step = max((row["step"] for row in rows), default=0)
    width = math.ceil(steps / PARTS)
    stretches = [Stretch(start, min(start + width, steps)) for start in range(0, min(last_step, steps), width)]
    episodes = [row for row in rows if row.get("kind") == "episode" and isinstance(row.get("outcome"), str)]
    for row in episodes:
        if stretches:
            stretch = stretches[min(max(row["step"] - 1, 0) // width, len(stretches) - 1)]
            stretch.outcomes[row["outcome"]] = stretch.outcomes.get(row["outcome"], 0) + 1
    train_rows = [row for row in rows if row.get("kind") == "train"]
    checkpoint = RunDir(root).last_checkpoint()
    return RunSummary(
        root=str(root), step=last_step, steps=steps,
        checkpoint=None if checkpoint is None else str(checkpoint.relative_to(root)),
        outcomes=dict(Counter(row["outcome"] for row in episodes)),
        stretches=stretches,
        latest={key: train_rows[-1][key] for key in ("step", "success_rate", "loss", "q_mean", "epsilon")
                if train_rows and key in train_rows[-1]},
    )

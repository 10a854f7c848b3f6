"""Z_target(s′, ·) of the transitions already evaluated since the last target sync.

The target network changes only when it is synced, and a transition's s′ never changes while the
transition is in the replay, so a transition drawn again within one target period needs no second
target pass: its row is looked up by the write number of its s′ (`Batch.next_serial`, unique over
the replay's life). Exact: a cached row is the row the pass gave. It pays where draws repeat within
a period: while the replay is still small (the start of a run, small replays, offline training from
a small dataset) most of them do. Over Table III's full pool of 40000, 32 × 800 draws repeat only
26 % (uniform) to 38 % (PER) of the time, and a pass over the rest of a batch costs about as much as
a full one on a CPU: no measurable gain there, and no loss (bench/bench_target_cache.py).

The cache is part of the agent's state (checkpoints carry it), so a resumed run looks up the same rows
as one that never stopped.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numpy as np
import torch
from torch import Tensor


class TargetCache:
    """Rows (actions, quantiles) by s′ serial; at most `limit` of them, cleared on every target sync."""

    def __init__(self, limit: int):
        if limit < 0:
            raise ValueError(f"limit must be >= 0, got {limit}")
        self.limit = int(limit)
        self._rows: dict[int, Tensor] = {}
        self.lookups = self.hits = 0  # since construction; for the metrics

    def __len__(self) -> int:
        return len(self._rows)

    def clear(self) -> None:
        self._rows.clear()

    def rows(self, serials: np.ndarray, compute: Callable[[Tensor], Tensor]) -> Tensor:
        """(B, A, N): the cached row of each serial, `compute(positions)` → (M, A, N) for the others.

        `positions` is a (M,) long tensor of the batch positions that missed (M ≥ 1), in batch order.
        """
        keys = serials.tolist()
        found = [self._rows.get(key) for key in keys]
        missing = [i for i, row in enumerate(found) if row is None]
        self.lookups += len(keys)
        self.hits += len(keys) - len(missing)
        if not missing:
            return torch.stack(cast(list[Tensor], found))  # every row was cached
        computed = compute(torch.tensor(missing, dtype=torch.long))  # (M, A, N)
        for i, row in zip(missing, computed):
            found[i] = row
            if len(self._rows) < self.limit:
                self._rows.setdefault(keys[i], row)
        return computed if len(missing) == len(keys) else torch.stack(cast(list[Tensor], found))  # all filled

    # -- checkpoints -------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Tensor]:
        serials = torch.tensor(list(self._rows), dtype=torch.int64)
        rows = torch.stack(list(self._rows.values())).cpu() if self._rows else torch.zeros(0)
        return {"serials": serials, "rows": rows}

    def load_state_dict(self, state: dict[str, Tensor], device: torch.device) -> None:
        rows = state["rows"].to(device)
        self._rows = dict(zip(state["serials"].tolist(), rows))

"""The run folder: resolved config, metrics.jsonl, checkpoints/ and the `last` pointer."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from qrkit.errors import QrkitError
from qrkit.files import write_atomically
from qrkit.train.checkpoint import load_checkpoint, save_checkpoint
from qrkit.train.config import TrainConfig

RUN_CONFIG = "config.json"
METRICS = "metrics.jsonl"
CHECKPOINTS = "checkpoints"
LAST = "last"


class RunError(QrkitError):
    """A run folder cannot be created, resumed or read."""


class RunDir:
    def __init__(self, root: str | Path):
        self.root = Path(root)

    @property
    def metrics_path(self) -> Path:
        return self.root / METRICS

    def start(self, settings: dict[str, Any], *, resume: bool) -> None:
        """Create the folder for a new run, or check that a resumed one was started the same way."""
        path = self.root / RUN_CONFIG
        if resume:
            if not path.exists():
                raise RunError(f"{self.root}: no run to resume (no {RUN_CONFIG})")
            recorded = json.loads(path.read_text())
            if recorded != settings:
                changed = sorted(k for k in set(recorded) | set(settings) if recorded.get(k) != settings.get(k))
                raise RunError(f"{self.root}: started with different {', '.join(changed)}; resume with the same options")
            return
        if self.root.exists() and any(self.root.iterdir()):
            raise RunError(f"{self.root}: exists and is not empty; pass --resume to continue the run there")
        (self.root / CHECKPOINTS).mkdir(parents=True, exist_ok=True)
        write_atomically(path, (json.dumps(settings, indent=2, sort_keys=True) + "\n").encode())

    def last_checkpoint(self) -> Path | None:
        pointer = self.root / LAST
        if not pointer.exists():
            return None
        return self.root / pointer.read_text().strip()

    def load_last(self) -> dict[str, Any] | None:
        path = self.last_checkpoint()
        if path is None:
            return None
        payload = load_checkpoint(path)
        if payload.get("weights_only"):
            raise RunError(f"{path}: weights alone (qrkit export-weights); a run resumes only from its own checkpoints")
        return payload

    def save(self, step: int, payload: dict[str, Any], keep: int) -> Path:
        """Write checkpoints/step_N.pt, point `last` at it, then keep only the newest `keep` (0: all)."""
        relative = Path(CHECKPOINTS) / f"step_{step:09d}.pt"
        save_checkpoint(self.root / relative, payload)
        write_atomically(self.root / LAST, f"{relative}\n".encode())
        if keep:
            for old in sorted((self.root / CHECKPOINTS).glob("step_*.pt"))[:-keep]:
                old.unlink()
        return self.root / relative


class Metrics:
    """Appends JSON rows to metrics.jsonl, first cut back to `keep_bytes` (a resumed run's checkpoint's rows)."""

    def __init__(self, path: Path, keep_bytes: int):
        if path.exists():
            with path.open("r+b") as stream:
                stream.truncate(keep_bytes)
        self._stream = path.open("ab")

    def write(self, row: dict[str, Any]) -> None:
        self._stream.write((json.dumps(row, sort_keys=True) + "\n").encode())

    def flush(self) -> int:
        """Flush to disk and return the file's size (what a checkpoint records)."""
        self._stream.flush()
        os.fsync(self._stream.fileno())
        return self._stream.tell()

    def close(self) -> None:
        self._stream.close()


def settings_of(config: TrainConfig, *, seed: int, datasets: list[str], offline: bool,
                record: str | None) -> dict[str, Any]:
    """What defines a run: a resume must match it exactly."""
    return {"config": config.to_dict(), "seed": seed, "datasets": datasets, "offline": offline, "record": record}

"""The run folder: resolved config, metrics.jsonl, checkpoints/ and the `last` pointer."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any, TypeVar

from qrkit.agents.checkpoint import (
    CHECKPOINT_NAME,
    CHECKPOINTS,
    LAST,
    CheckpointError,
    last_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from qrkit.config import changed_fields
from qrkit.errors import QrkitError
from qrkit.files import LOCK_FILE, TEMP_SUFFIX, exclusive, open_own, open_regular, read_json, write_atomically
from qrkit.numbers import is_count, loads
from qrkit.train.config import TrainConfig

T = TypeVar("T")

RUN_CONFIG = "config.json"
METRICS = "metrics.jsonl"


class RunError(QrkitError):
    """A run folder cannot be created, resumed or read."""


class RunDir:
    def __init__(self, root: str | Path):
        self.root = Path(root)

    def locked(self) -> AbstractContextManager[None]:
        """The run folder, created if need be and locked: two trainings in one folder would interleave."""
        if os.path.lexists(self.root) and not self.root.is_dir():
            raise RunError(f"{self.root}: exists and is not a folder")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunError(f"{self.root}: cannot create the run folder ({exc.strerror or exc})") from None
        return exclusive(self.root, "a qrkit training run")

    @property
    def metrics_path(self) -> Path:
        return self.root / METRICS

    def start(self, settings: dict[str, Any], *, resume: bool, overwrite: bool = False,
              machine: dict[str, Any] | None = None, data: dict[str, Any] | None = None) -> None:
        """Create the folder for a new run, or check that a resumed one was started the same way.

        A resumed run may only grow its `steps` (a finished run extended: PER's beta then anneals over
        the new budget from where it stood). `overwrite` replaces a run folder, and only one: it removes
        what a run writes and refuses a folder holding anything else. `machine` (`qrkit.kernels.machine`)
        is recorded beside the settings of a new run, as provenance: a run may resume on another machine. So is
        `data` (`LoggedData.to_dict`): what its --dataset logs held and what its replay kept of them.
        """
        path = self.root / RUN_CONFIG
        if resume:
            if not path.is_file():
                raise RunError(f"{self.root}: no run to resume (no {RUN_CONFIG})")
            recorded = read_settings(path)
            started_on = recorded.pop("machine", None)
            logged = recorded.pop("data", None)
            # A config written before a field existed reads as that field's default.
            recorded["config"] = _filled(recorded["config"], path)
            changed = changed_fields(recorded, settings)
            if changed == ["config.steps"] and settings["config"]["steps"] > recorded["config"]["steps"]:
                extended = {**settings, **({} if started_on is None else {"machine": started_on}),
                            **({} if logged is None else {"data": logged})}
                write_atomically(path, _settings_bytes(extended))  # extended: the run now aims further
            elif changed:
                shown = ", ".join(f"{field} ({_get(recorded, field)!r} then, {_get(settings, field)!r} now)"
                                  for field in changed[:3])
                shown += f" and {len(changed) - 3} more" if len(changed) > 3 else ""
                raise RunError(f"{self.root}: started with a different {shown}; resume with the same options "
                               "(only a larger --steps may change)")
            return
        if self.root.exists() and any(entry.name != LOCK_FILE for entry in self.root.iterdir()):
            if not overwrite:
                raise RunError(f"{self.root}: exists and is not empty; pass --resume to continue the run there, or "
                               "--overwrite to replace it")
            self._remove_run()
        (self.root / CHECKPOINTS).mkdir(parents=True, exist_ok=True)
        extras = {key: value for key, value in (("machine", machine), ("data", data)) if value is not None}
        write_atomically(path, _settings_bytes({**settings, **extras}))

    def _remove_run(self) -> None:
        """Delete a run folder's own files, after checking that nothing else is there."""
        if not (self.root / RUN_CONFIG).is_file():
            raise RunError(f"{self.root}: not a run folder (no {RUN_CONFIG}); --overwrite replaces only runs")
        ours = {RUN_CONFIG, METRICS, LAST, CHECKPOINTS} | {name + TEMP_SUFFIX for name in (RUN_CONFIG, LAST)}
        checkpoints = self.root / CHECKPOINTS
        others = [entry.name for entry in self.root.iterdir() if entry.name not in ours | {LOCK_FILE}]
        if checkpoints.is_dir() and not checkpoints.is_symlink():
            others += [f"{CHECKPOINTS}/{entry.name}" for entry in checkpoints.iterdir()
                       if not (CHECKPOINT_NAME.fullmatch(entry.name) and entry.is_file() and not entry.is_symlink())]
        elif checkpoints.exists() or checkpoints.is_symlink():
            others.append(CHECKPOINTS)
        if others:
            raise RunError(f"{self.root}: holds {others[0]}, which qrkit train did not write; --overwrite "
                           "leaves it alone, so move it or choose another --out")
        if checkpoints.is_dir():
            for entry in checkpoints.iterdir():
                entry.unlink()
        for name in ours - {CHECKPOINTS}:
            if (self.root / name).is_symlink() or (self.root / name).is_file():
                (self.root / name).unlink()

    def last_checkpoint(self) -> Path | None:
        """The checkpoint `last` points at; the pointer may only name a checkpoint of this run's own."""
        try:
            return last_checkpoint(self.root)
        except CheckpointError as exc:
            raise RunError(str(exc)) from None

    def load_last(self, restore: Callable[[dict[str, Any]], T],
                  on_note: Callable[[str], None] | None = None) -> T | None:
        """What `restore` makes of the newest checkpoint that loads and that it takes (it raises CheckpointError
        for one that does not fit the run): the one `last` names, or when that one is damaged (a disk that
        filled up, a copy cut short, tampered tensors), the newest older one, with a note saying so."""
        path = self.last_checkpoint()
        if path is None:
            return None
        older = sorted((p for p in (self.root / CHECKPOINTS).glob("step_*.pt") if p.name < path.name), reverse=True)
        problem: str | None = None  # why the checkpoint `last` names was passed over
        for candidate in [path, *older]:
            try:
                payload = load_checkpoint(candidate, inside=self.root)
                if payload.get("weights_only"):
                    raise RunError(f"{candidate}: weights alone (qrkit export-weights); a run resumes only from "
                                   "its own checkpoints")
                restored = restore(payload)
            except CheckpointError as exc:
                text = str(exc)
                problem = problem or (text if text.startswith(str(candidate)) else f"{candidate}: {text}")
                continue
            if candidate != path and on_note is not None:
                on_note(f"{problem}; resuming from {candidate.name}, the newest intact checkpoint")
            return restored
        raise RunError(f"{problem}; and no older checkpoint in {self.root / CHECKPOINTS} loads")

    def save(self, step: int, payload: dict[str, Any], keep: int) -> Path:
        """Write checkpoints/step_N.pt, point `last` at it, then keep only the newest `keep` (0: all)."""
        relative = Path(CHECKPOINTS) / f"step_{step:09d}.pt"
        save_checkpoint(self.root / relative, payload)
        write_atomically(self.root / LAST, f"{relative}\n".encode())
        if keep:
            for old in sorted((self.root / CHECKPOINTS).glob("step_*.pt"))[:-keep]:
                old.unlink()
        return self.root / relative


def is_run_dir(path: Path) -> bool:
    """A folder with a run's config.json and metrics.jsonl, whatever they turn out to be (a FIFO or a
    link there is a damaged run, refused when read, not some other kind of folder)."""
    return os.path.lexists(path / RUN_CONFIG) and os.path.lexists(path / METRICS)


MAX_METRICS_BYTES = 1 << 28
MAX_METRICS_LINE = 1 << 16
"""A metrics row qrkit writes is under 1 kB; a longer line is not one (and nested JSON costs ~35× its size)."""
MAX_METRICS_LINES = 1 << 20
"""A 435000-step run writes about 20000 rows: a million lines is no run's log (and would take seconds)."""


class MetricsRows:
    """The rows of `root`/metrics.jsonl, read a line at a time as they are iterated.

    A torn last line (a run killed mid-write) is ignored; a line that is not JSON, or not an object with a
    step, is one RunError line. A row qrkit cannot have written (a number beyond `qrkit.numbers`' limits, a
    step that is not a count) is left out and counted in `skipped`: the rest of a stranger's log still reads.
    """

    def __init__(self, root: Path):
        self.path = root / METRICS
        self.root = root
        self.skipped = 0

    def __iter__(self) -> Iterator[dict[str, Any]]:
        path = self.path
        with open_regular(path, limit=MAX_METRICS_BYTES, inside=self.root, error=RunError) as stream:
            pending: tuple[int, bytes] | None = None  # a line that did not parse: fine only if it is the last
            for number, line in enumerate(iter(lambda: stream.readline(MAX_METRICS_LINE + 1), b""), start=1):
                if pending is not None:
                    raise RunError(f"{path}: line {pending[0]} is not JSON")
                if number > MAX_METRICS_LINES:
                    raise RunError(f"{path}: more than the {MAX_METRICS_LINES} lines of any run's metrics")
                if len(line) > MAX_METRICS_LINE:
                    raise RunError(f"{path}: line {number} is longer than any metrics row ({MAX_METRICS_LINE} bytes)")
                if not line.strip():
                    continue
                try:
                    row = loads(line, any_float=True)  # a diverged loss is a measurement too: NaN, inf, 1e30
                except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
                    pending = (number, line)
                    continue
                except ValueError:  # a number out of range, a key given twice
                    self.skipped += 1
                    continue
                if not isinstance(row, dict) or "step" not in row:
                    raise RunError(f"{path}: line {number} is not a metrics row (no step)")
                if not is_count(row["step"]):
                    self.skipped += 1
                    continue
                yield row


def read_metrics(root: Path) -> list[dict[str, Any]]:
    """Every row of `root`/metrics.jsonl that qrkit could have written (`MetricsRows`)."""
    return list(MetricsRows(root))


class Metrics:
    """Appends JSON rows to metrics.jsonl, first cut back to `keep_bytes` (a resumed run's checkpoint's rows).

    A symlink or anything but a regular file there is refused (cutting it would cut the file it points at),
    and so is a `keep_bytes` beyond the file's size (a checkpoint's count, which a stranger may have set to
    make a terabyte of sparse file)."""

    def __init__(self, path: Path, keep_bytes: int):
        if not isinstance(keep_bytes, int) or isinstance(keep_bytes, bool):
            raise RunError(f"{path}: the checkpoint's count of metrics bytes is not a count "
                           f"({type(keep_bytes).__name__})")
        fd = open_own(path, os.O_RDWR, error=RunError)
        size = os.fstat(fd).st_size
        if keep_bytes > size or keep_bytes < 0:
            os.close(fd)
            raise RunError(f"{path}: the checkpoint counts {keep_bytes} bytes of metrics, the file holds {size}")
        if keep_bytes and os.pread(fd, 1, keep_bytes - 1) != b"\n":  # cutting there would leave half a row
            os.close(fd)
            raise RunError(f"{path}: changed since the checkpoint (its byte {keep_bytes} is not the end of a row); "
                           "resuming would cut a row in two")
        os.ftruncate(fd, keep_bytes)
        self._stream = os.fdopen(fd, "r+b")
        self._stream.seek(0, os.SEEK_END)

    def write(self, row: dict[str, Any]) -> None:
        self._stream.write((json.dumps(row, sort_keys=True) + "\n").encode())

    def flush(self) -> int:
        """Flush to disk and return the file's size (what a checkpoint records)."""
        self._stream.flush()
        os.fsync(self._stream.fileno())
        return self._stream.tell()

    def close(self) -> None:
        self._stream.close()


def read_settings(path: Path) -> dict[str, Any]:
    """A run's config.json: what it was started with (`settings_of`)."""
    settings = read_json(path, limit=1 << 20, what="run config", inside=path.parent, error=RunError)
    if not isinstance(settings, dict) or not isinstance(settings.get("config"), dict):
        raise RunError(f"{path}: not a run config")
    return settings


def _filled(config: dict[str, Any], path: Path) -> dict[str, Any]:
    try:
        return TrainConfig.from_dict(config).to_dict()
    except QrkitError as exc:
        raise RunError(f"{path}: {exc}") from None


def _settings_bytes(settings: dict[str, Any]) -> bytes:
    return (json.dumps(settings, indent=2, sort_keys=True) + "\n").encode()


def _get(data: Any, dotted: str) -> Any:
    for key in dotted.split("."):
        data = data.get(key) if isinstance(data, dict) else None
    return data


def settings_of(config: TrainConfig, *, seed: int, datasets: list[str], offline: bool,
                record: str | None, validation: list[str] | None = None) -> dict[str, Any]:
    """What defines a run: a resume must match it exactly. `validation` (held-out logs) is recorded where given."""
    return {"config": config.to_dict(), "seed": seed, "datasets": datasets, "offline": offline, "record": record,
            **({"validation": validation} if validation else {})}

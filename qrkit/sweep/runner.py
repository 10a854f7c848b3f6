"""Run a sweep's cells that are not finished yet, on worker processes here or as Ray tasks.

The sweep folder DIR holds the resolved spec (`spec.json`), `sweep.log` and one folder per cell
(see `qrkit.sweep.cell`). A rerun skips finished cells and continues the others exactly; a spec that
differs from the stored one in anything but its seeds is refused, naming the fields. Each cell is a
pure function of the spec and its (algorithm, seed), trained on the torch threads the spec gives it (one by
default) and evaluated on one, so the results are the same on any backend and with any number of workers.
"""

from __future__ import annotations

import functools
import json
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qrkit.errors import ConfigError, QrkitError, check_format
from qrkit.files import LOCK_FILE, exclusive, open_appending, write_atomically
from qrkit.parallel import unordered_map
from qrkit.sweep.cell import CELLS, is_finished, read_json, run_cell
from qrkit.sweep.reuse import copy_finished
from qrkit.sweep.spec import (
    SPEC_FORMAT,
    SPEC_VERSION,
    Cell,
    SweepSpec,
    cells,
    check_resolved,
    spec_changes,
    threads_changed,
)
from qrkit.typed import plain

SPEC_FILE = "spec.json"
LOG_FILE = "sweep.log"
BACKENDS = ("local", "ray")


class SweepError(QrkitError):
    """A sweep folder cannot be used, or a cell failed."""


@dataclass(frozen=True)
class Progress:
    """What the runner says after each cell: the cell's own summary, and how far the sweep is."""

    summary: dict[str, Any]
    finished: int
    total: int
    skipped: int
    elapsed: float
    eta: float | None


def run_sweep(spec: SweepSpec, root: str | Path, *, backend: str = "local", workers: int = 1,
              address: str | None = None, on_cell: Callable[[Progress], None] | None = None,
              reuse: Sequence[str | Path] = ()) -> list[dict[str, Any]]:
    """Run every unfinished cell of the resolved `spec` into `root`; returns the summaries of the cells run.
    A cell not started here that a sweep folder of `reuse` finished with the same configuration is copied
    from there instead (`qrkit.sweep.reuse`)."""
    if backend not in BACKENDS:
        raise SweepError(f"unknown backend {backend!r} (choose from: {', '.join(BACKENDS)})")
    if address is not None and backend != "ray":
        raise SweepError("--address names a Ray cluster: it needs --backend ray")
    root = Path(root)
    sources = _sources(root, reuse)  # before DIR is made: a wrong --reuse leaves nothing behind
    root.mkdir(parents=True, exist_ok=True)
    with exclusive(root, "a qrkit sweep"):
        _store_spec(root, spec)
        if (root / CELLS).is_symlink() or ((root / CELLS).exists() and not (root / CELLS).is_dir()):
            raise SweepError(f"{root / CELLS}: a link or not a folder; a sweep writes its cells in a folder of its own")
        every = cells(spec)
        todo = [cell for cell in every if not is_finished(root, cell) and not _reused(root, spec, cell, sources)]
        skipped = len(every) - len(todo)
        _log(root, f"{backend} backend, {workers} workers: {len(todo)} cells to run, {skipped} finished before"
                   + _threads_note(spec, todo))
        where = str(root.resolve())
        results = (unordered_map(functools.partial(_run_one, where, spec), todo, workers=workers)
                   if backend == "local" else _ray_map(where, spec, todo, workers=workers, address=address))
        started, summaries = time.perf_counter(), []
        for summary in results:
            summaries.append(summary)
            elapsed = time.perf_counter() - started
            left = len(todo) - len(summaries)
            eta = elapsed / len(summaries) * left if left else None  # cells finish `workers` at a time
            progress = Progress(summary, skipped + len(summaries), len(every), skipped, elapsed, eta)
            _log(root, f"{summary['cell']}: done in {summary['seconds']:.0f} s ({progress.finished}/{progress.total})")
            if on_cell is not None:
                on_cell(progress)
    return summaries


def _threads_note(spec: SweepSpec, todo: list[Cell]) -> str:
    """What the cells to run train on, where that is not one torch thread each."""
    counts = Counter(spec.threads_for(cell) for cell in todo if cell.algorithm is not None)
    if set(counts) <= {1}:
        return ""
    return "; torch threads a training cell: " + ", ".join(
        f"{threads} ({count} cell{'s' if count > 1 else ''})" for threads, count in sorted(counts.items()))


def read_spec(root: str | Path) -> SweepSpec:
    """The resolved spec a sweep folder was run with."""
    path = Path(root) / SPEC_FILE
    data = read_json(path, "sweep spec", root)
    check_format(data, path, "sweep spec", SPEC_FORMAT, SPEC_VERSION, SweepError)
    try:
        return check_resolved(data)
    except ConfigError as exc:
        raise SweepError(f"{path}: a damaged sweep spec ({exc})") from None


def _sources(root: Path, reuse: Sequence[str | Path]) -> list[tuple[Path, SweepSpec]]:
    """Each sweep folder to reuse cells from, with its spec; checked before anything is written."""
    sources = []
    for folder in map(Path, reuse):
        try:
            itself = folder.resolve() == root.resolve()
        except RuntimeError:
            raise SweepError(f"{folder} or {root}: a loop of links") from None
        except OSError as exc:
            raise SweepError(f"{folder}: cannot be resolved ({exc.strerror or exc})") from None
        if itself:
            raise SweepError(f"{folder}: is the sweep folder itself; --reuse names another sweep's folder")
        if not (folder / SPEC_FILE).is_file():
            raise SweepError(f"{folder}: holds no sweep (no {SPEC_FILE}); --reuse names a sweep folder")
        sources.append((folder, read_spec(folder)))
    return sources


def _reused(root: Path, spec: SweepSpec, cell: Cell, sources: list[tuple[Path, SweepSpec]]) -> bool:
    for folder, source in sources:
        try:
            copied = copy_finished(root, folder, source, spec, cell)
        except QrkitError as exc:
            raise SweepError(f"--reuse {folder}: cell {cell.name}: {exc}") from None
        if copied:
            _log(root, f"{cell.name}: reused from {folder.resolve()}")
            return True
    return False


def _run_one(root: str, spec: SweepSpec, cell: Cell) -> dict[str, Any]:
    try:
        return run_cell(root, spec, cell)
    except QrkitError as exc:  # name the cell; a plain message crosses process and Ray boundaries intact
        raise SweepError(f"cell {cell.name}: {exc}") from None


def _store_spec(root: Path, spec: SweepSpec) -> None:
    path = root / SPEC_FILE
    if path.exists():
        stored = read_spec(root)
        changed = spec_changes(stored, spec)
        if changed:
            shown = ", ".join(changed[:5]) + (f" and {len(changed) - 5} more" if len(changed) > 5 else "")
            raise SweepError(f"{root}: was run with a different spec ({shown}); use another --out, or the spec "
                             "it was run with (only seeds, and the threads of cells not finished, may change)")
        rethreaded = threads_changed(stored, spec, [cell for cell in cells(spec) if is_finished(root, cell)])
        if rethreaded:
            name, then, now = rethreaded[0]
            raise SweepError(f"{root}: cell {name} finished on {then} torch threads, and the spec gives it {now}; a "
                             "finished cell keeps the threads it trained on (give them in the spec's `threads`)")
    elif any(entry.name != LOCK_FILE for entry in root.iterdir()):
        raise SweepError(f"{root}: exists, is not empty and holds no sweep; choose another --out")
    write_atomically(path, (json.dumps(plain(spec), indent=1, sort_keys=True) + "\n").encode())


def _log(root: Path, line: str) -> None:
    with open_appending(root / LOG_FILE) as stream:  # never through a stranger's link
        stream.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}\n".encode())


def _ray_map(root: str, spec: SweepSpec, todo: list[Cell], *, workers: int,
             address: str | None) -> Iterator[dict[str, Any]]:
    """Each cell a Ray task declaring its torch threads as CPUs (and one GPU on cuda), results as they finish.

    Without `address` a local Ray instance with `workers` CPUs is started here and stopped at the
    end; with one, the tasks go to that cluster, whose nodes must all see DIR (a shared filesystem).
    """
    try:
        import ray
    except ImportError:
        raise SweepError("--backend ray needs Ray: pip install 'qrkit[ray]'") from None
    if not todo:
        return
    pending: list = []
    started_here = not ray.is_initialized()
    most = max(spec.threads_for(cell) for cell in todo)
    if started_here:  # a local instance holds at least the largest cell, or that cell would never start
        ray.init(address=address, num_cpus=None if address else max(workers, most), include_dashboard=False,
                 logging_level="error",  # type: ignore[arg-type]  # ray's stub says int; it takes a name too
                 configure_logging=True, log_to_driver=False,
                 # Ray nices its workers (15) to keep a driver responsive; a cell is the work itself, and
                 # niced it starves beside any other load (measured: 12x slower on this busy machine).
                 runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", "RAY_worker_niceness": "0", **_kernel_caps(spec)}})
    try:
        cpus = ray.cluster_resources().get("CPU", 0)
        if most > cpus:
            raise SweepError(f"a cell trains on {most} torch threads, and the Ray cluster has {cpus:g} CPUs: it would "
                             "never start; give it fewer in the spec's `threads`")
        task = ray.remote(num_cpus=1, num_gpus=1 if spec.device == "cuda" else 0, max_retries=0)(_run_one)
        shared = ray.put(spec)
        pending = [task.options(num_cpus=spec.threads_for(cell)).remote(root, shared, cell) for cell in todo]
        while pending:
            [done], pending = ray.wait(pending, num_returns=1)
            try:
                yield ray.get(done)
            except ray.exceptions.RayTaskError as exc:
                if isinstance(exc.cause, QrkitError):
                    raise SweepError(str(exc.cause)) from None
                raise
    finally:
        for ref in pending:  # after a failure, on a cluster that outlives this command
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()


def _kernel_caps(spec: SweepSpec) -> dict[str, str]:
    """The reproducible mode's variables where a cell trains in it: Ray's workers start with the cluster's
    environment, not this process's, and torch must find them as it loads."""
    from qrkit.kernels import REPRODUCIBLE_ENV

    return dict(REPRODUCIBLE_ENV) if any(c.get("reproducible") for c in spec.algorithms.values()) else {}

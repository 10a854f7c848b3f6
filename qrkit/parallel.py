"""Map a function over items in spawned worker processes, or in this process for one worker.

Workers keep their state in a module-level dict that `initializer` fills once per process (a
PyBullet scene, a loaded checkpoint), so each item costs only its own work.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from typing import Any

MAX_WORKERS = 256
"""The most worker processes a command may start: more than the cores of any machine qrkit runs on, each a
Python with PyBullet or torch loaded (hundreds of MB), would only exhaust memory."""
MAX_THREADS = 1024
"""The most torch threads a run may ask for (`qrkit train --threads`): beyond any machine's cores."""


def pool_map(
    function: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    workers: int,
    initializer: Callable[..., None],
    initargs: tuple = (),
    cleanup: Callable[[], None] = lambda: None,
    in_order: bool = True,
) -> Iterator[Any]:
    """`function(item)` for each item: results in item order whatever the number of workers, or with
    `in_order=False` as they finish (a result then never waits for a slower item before it).

    With one worker (or one item) everything runs here and `cleanup` runs at the end; worker
    processes are simply ended with the pool.
    """
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        initializer(*initargs)
        try:
            yield from map(function, items)
        finally:
            cleanup()
        return
    # spawn, not fork: a forked PyBullet or torch state is not safe to reuse.
    context = multiprocessing.get_context("spawn")
    with context.Pool(min(workers, len(items)), initializer=_in_worker, initargs=(initializer, initargs)) as pool:
        yield from (pool.imap if in_order else pool.imap_unordered)(function, items)


def unordered_map(function: Callable[[Any], Any], items: Iterable[Any], *, workers: int) -> Iterator[Any]:
    """`function(item)` for each item, results as they finish: each item a long job of its own.

    Each job gets a fresh process, so one job's memory (a replay buffer) never outlives it; after a
    failure the jobs not yet started are cancelled.
    """
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        yield from map(function, items)
        return
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(min(workers, len(items)), mp_context=context, initializer=_in_worker,
                                                initargs=(_nothing, ()), max_tasks_per_child=1) as pool:
        futures = [pool.submit(function, item) for item in items]
        try:
            for future in concurrent.futures.as_completed(futures):
                yield future.result()
        finally:
            for future in futures:
                future.cancel()


def _nothing() -> None:
    pass


def _in_worker(initializer: Callable[..., None], initargs: tuple) -> None:
    _die_with_parent()
    initializer(*initargs)


def _die_with_parent() -> None:
    """A worker outliving a killed parent would keep writing files into its output. The signal is armed only from
    here on, so a parent killed while this worker was starting (a pool spawns a process for each job) is checked
    for: seen once as an orphan that locked a sweep cell's run after the kill, refusing the rerun."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG, Linux only
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:
        os._exit(1)

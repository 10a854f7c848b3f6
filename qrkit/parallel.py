"""Map a function over items in spawned worker processes, in order, or in this process for one worker.

Workers keep their state in a module-level dict that `initializer` fills once per process (a
PyBullet scene, a loaded checkpoint), so each item costs only its own work.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import signal
from collections.abc import Callable, Iterable, Iterator
from typing import Any


def ordered_map(
    function: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    workers: int,
    initializer: Callable[..., None],
    initargs: tuple = (),
    cleanup: Callable[[], None] = lambda: None,
) -> Iterator[Any]:
    """`function(item)` for each item, results in item order whatever the number of workers.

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
        yield from pool.imap(function, items)


def _in_worker(initializer: Callable[..., None], initargs: tuple) -> None:
    _die_with_parent()
    initializer(*initargs)


def _die_with_parent() -> None:
    """A worker outliving a killed parent would keep writing files into its output."""
    try:
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG, Linux only
    except (OSError, AttributeError):
        pass

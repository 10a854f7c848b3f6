"""pybullet, imported without the banner its C module prints ("pybullet build time: …").

The banner lands in the middle of `--help`, tables, JSON and every worker's log. It is written with
C stdio at import (to stderr, and buffered where that is a file), so the import runs with file
descriptors 1 and 2 on /dev/null, and C's buffers are flushed there before they come back.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from types import ModuleType


def _import_quietly() -> ModuleType:
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(1), os.dup(2)]
    except (OSError, ValueError, AttributeError):  # no usable standard streams: nothing to keep clean
        import pybullet

        return pybullet
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        import pybullet

        _flush_c_stdio()
    finally:
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(null)
    return pybullet


def _flush_c_stdio() -> None:
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).fflush(None)


pybullet = _import_quietly()

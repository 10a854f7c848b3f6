"""Keep freed memory in the process for reuse, so a training step does not page-fault its tensors in anew.

glibc's malloc maps blocks above its mmap threshold straight from the system and gives them back on
`free`, and it trims free memory off the top of the heap beyond its trim threshold. Both thresholds
adapt to the blocks freed so far, but with several large tensors alive at once (a 32 × 4 × 80 × 80
float32 batch is 13 MB) a training step's memory still goes back to the system and is page-faulted in
again the next step (tests/test_malloc.py counts the faults). On a CPU that costs an update of the
`paper-literal` network about 15–20 %. PyTorch recommends jemalloc or tcmalloc for the same reason; fixing glibc's
two thresholds needs neither.
"""

from __future__ import annotations

import ctypes
import os
import sys

# <malloc.h>: mallopt parameters.
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# glibc refuses an mmap threshold above its DEFAULT_MMAP_THRESHOLD_MAX (32 MiB on 64-bit): larger
# blocks are rare in training and still come from mmap.
MMAP_THRESHOLD = 32 << 20
# Free memory at the top of the heap beyond this goes back to the system; below it stays for reuse.
TRIM_THRESHOLD = 1 << 30


def keep_freed_memory() -> bool:
    """Fix glibc malloc's mmap and trim thresholds for this process; False where it is not glibc.

    Process-wide and permanent: memory freed by one step is reused by the next instead of being
    returned to the system, so the resident size stays near the peak of a step rather than falling
    between steps.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and other C libraries
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def available_memory() -> int | None:
    """Bytes the system can give this process now without swapping (Linux's MemAvailable); None where unknown."""
    try:
        with open("/proc/meminfo", "rb") as stream:
            for line in stream:
                if line.startswith(b"MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None

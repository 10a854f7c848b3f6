"""keep_freed_memory: after it, a same-sized large block freed and allocated again is not faulted in anew."""

from __future__ import annotations

import subprocess
import sys

import pytest

# In a fresh interpreter: the setting is process-wide, and the faults before it are the baseline.
PROBE = """
import resource, numpy as np
from qrkit.malloc import keep_freed_memory

def step():
    # Three live 13 MiB blocks (a 32 x 4 x 80 x 80 float32 batch each), written in full, then freed:
    # a training step's pattern.
    blocks = [np.ones(13 << 18, np.float32) for _ in range(3)]

def faults_per_step():
    step()  # warm-up
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        step()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start) / 20

before = faults_per_step()
kept = keep_freed_memory()
after = faults_per_step()
print(before, kept, after)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True).stdout
    before, kept, after = out.split()
    assert kept == "True"
    pages = 3 * (13 << 20) / 4096
    assert float(before) > 0.1 * pages  # glibc returns freed blocks to the system and faults them in anew
    assert float(after) < 0.01 * pages  # now the freed blocks are reused as they are

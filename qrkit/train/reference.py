"""A short fixed training whose numbers are known: what `qrkit doctor` checks a machine against.

200 env steps of the `fast` preset (seed 3, learning from step 64, a target copy every 50 steps), on one
torch thread: the simulator, the replay, the updates and the logged metrics in under a second of
training. Its digest covers the final online and target weights, the logged losses and the episode
returns. In the reproducible mode (`qrkit.kernels`) it is `REFERENCE_DIGEST` on any x86-64 CPU with AVX2
(tests/test_agent_digest.py checks it, and that the same mode gave the same bytes on two CPU types).
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REFERENCE_DIGEST = "b8c09f1796ea729cc8d047c441af9ef14b39ea719a50eaa34e357c977273f8dc"
"""sha256 of `reference_run` in the reproducible mode, torch 2.13.0 (recorded on an AVX2-only AMD EPYC from
the code of 395fdaf, whose numbers every later commit keeps)."""
REFERENCE_TORCH = "2.13.0"


def feed_tensors(digest: Any, state_dict: dict[str, Any]) -> None:
    """Every tensor in state dict order into `digest`: its name, dtype, shape and bytes."""
    for name, tensor in state_dict.items():
        digest.update(f"{name} {tensor.dtype} {tuple(tensor.shape)}".encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())


def reference_run(folder: str | Path) -> dict[str, Any]:
    """Train the reference run into `folder`/run (one torch thread); its digest and the numbers behind it
    (the logged losses and the episode returns)."""
    import torch

    from qrkit.agents.checkpoint import last_checkpoint, load_checkpoint
    from qrkit.train.config import train_preset
    from qrkit.train.loop import train

    config = train_preset("fast")
    config.steps, config.checkpoint_every, config.log_every = 200, 200, 50
    config.agent.learning_starts, config.agent.target_update = 64, 50
    config.validate()
    run = Path(folder) / "run"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # threads may split a sum differently
    try:
        train(run, config, seed=3)
    finally:
        torch.set_num_threads(threads)
    checkpoint = last_checkpoint(run)
    assert checkpoint is not None  # the run has just saved its final one
    payload = load_checkpoint(checkpoint)
    digest = hashlib.sha256()
    for part in ("online", "target"):
        feed_tensors(digest, payload["agent"][part])
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    losses = [row["loss"] for row in rows if row["kind"] == "train"]
    returns = [row["return"] for row in rows if row["kind"] == "episode"]
    digest.update(struct.pack(f"<{len(losses)}d", *losses) + struct.pack(f"<{len(returns)}d", *returns))
    return {"digest": digest.hexdigest(), "numbers": {"losses": losses, "returns": returns}}


@dataclass(frozen=True)
class ReferenceCheck:
    """`check_reference`'s result."""

    digest: str | None
    """What this machine computed in the reproducible mode; None where it could not run."""
    problem: str | None
    """Why it could not run (the mode unsupported, another torch, the run failed); None where it ran."""
    seconds: float

    @property
    def matches(self) -> bool:
        return self.digest == REFERENCE_DIGEST


_RUN_REFERENCE = """
import json, tempfile
from qrkit.train.reference import reference_run
with tempfile.TemporaryDirectory() as folder:
    print(json.dumps(reference_run(folder)["digest"]))
"""


def check_reference(timeout: float = 600) -> ReferenceCheck:
    """Train the reference run in a fresh interpreter started in the reproducible mode (torch reads the caps
    as it loads) and compare its digest with `REFERENCE_DIGEST`."""
    import subprocess
    import sys
    import time
    from importlib import metadata

    from qrkit.kernels import THREAD_VARIABLES, reproducible_environ, unsupported

    started = time.perf_counter()
    problem = unsupported()
    torch_version = metadata.version("torch").split("+")[0]
    if problem is None and torch_version != REFERENCE_TORCH:
        problem = f"the reference was recorded with torch {REFERENCE_TORCH}; this is torch {torch_version}"
    if problem is not None:
        return ReferenceCheck(None, problem, 0.0)
    env = reproducible_environ({k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES})
    try:
        result = subprocess.run([sys.executable, "-c", _RUN_REFERENCE], capture_output=True, text=True,
                                timeout=timeout, env={**env, "OMP_NUM_THREADS": "1"})
    except subprocess.TimeoutExpired:
        return ReferenceCheck(None, f"the reference run took more than {timeout:.0f} s", time.perf_counter() - started)
    seconds = time.perf_counter() - started
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["no message"])[-1]
        return ReferenceCheck(None, f"the reference run failed: {last[:300]}", seconds)
    return ReferenceCheck(json.loads(result.stdout.strip().splitlines()[-1]), None, seconds)

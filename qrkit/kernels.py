"""The CPU and the floating-point kernels torch runs on, and the reproducible mode that caps them.

torch's CPU kernels are chosen per machine at run time: ATen's vectorised ops by the CPU's capability
(AVX2, AVX512, ...), oneDNN's convolutions and LSTMs by its instruction sets (AVX512, AMX, ...), MKL's
matrix products by its own dispatch. Each rounds differently, so the same seed trains different weights
on two CPU types. The reproducible mode caps all three at AVX2 with the variables of `REPRODUCIBLE_ENV`;
with them the recorded training digests were bit-identical on an AVX-512 AMD EPYC and on an AVX2-only
AMD EPYC (tests/test_agent_digest.py, `qrkit doctor`). The variables are read when torch loads its
libraries, so they must be in the environment before `import torch`: `check_reproducible` refuses to go
on where they could not have taken effect, and the CLI restarts itself with them (`qrkit --help`).

This module does not import torch.
"""

from __future__ import annotations

import functools
import os
import platform
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TypedDict

from qrkit.errors import QrkitError

REPRODUCIBLE_ENV: dict[str, str] = {
    "MKL_CBWR": "AVX2,STRICT",  # MKL's conditional numerical reproducibility, AVX2 code paths, strict
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # oneDNN's convolutions, LSTMs and matmuls: AVX2 kernels at most
    "ATEN_CPU_CAPABILITY": "avx2",  # ATen's vectorised elementwise and reduction kernels
}
"""The kernel caps of the reproducible mode: every x86-64 CPU with AVX2 and FMA then computes alike."""
REQUIRED_FLAGS = ("avx2", "fma")
"""What the capped kernels need of the CPU."""
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
SHOWN_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx_vnni", "avx512f", "avx512bw", "avx512vl", "avx512_vnni",
               "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8")
"""The CPU flags that decide which kernels run (of the hundred /proc/cpuinfo lists)."""
_CPUINFO_BYTES = 1 << 22


class Cpu(TypedDict):
    model: str
    machine: str
    cores: int | None
    flags: list[str]
    """The kernel-relevant flags of `SHOWN_FLAGS` it has."""


class KernelError(QrkitError):
    """The kernels asked for cannot run here, or the reproducible mode is not in force."""


@functools.cache
def cpu() -> Cpu:
    """The CPU's model and the kernel-relevant flags it has (from /proc/cpuinfo on Linux)."""
    model, flags = platform.processor() or platform.machine(), set[str]()
    path = Path("/proc/cpuinfo")
    try:
        with path.open("rb") as stream:
            text = stream.read(_CPUINFO_BYTES).decode("ascii", "replace")
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name" and value.strip():
            model = value.strip()
        elif key.strip() == "flags" and not flags:
            flags = set(value.split())
    return {"model": model, "machine": platform.machine(), "cores": os.cpu_count(),
            "flags": [flag for flag in SHOWN_FLAGS if flag in flags]}


def kernel_settings() -> dict[str, object]:
    """The variables that choose torch's kernels and threads as this process sees them (None: unset), and,
    once torch is loaded, what it took: ATen's capability and its thread count."""
    settings: dict[str, object] = {name: os.environ.get(name) for name in (*REPRODUCIBLE_ENV, *THREAD_VARIABLES)}
    settings["reproducible"] = reproducible_problems() == []
    torch = sys.modules.get("torch")
    if torch is not None:
        settings["aten_capability"] = torch.backends.cpu.get_cpu_capability()
        settings["torch_threads"] = torch.get_num_threads()
    return settings


def machine() -> dict[str, object]:
    """What a run's provenance records of where it ran: the CPU and the kernel settings."""
    return {"cpu": cpu(), "kernels": kernel_settings()}


def reproducible_environ(base: Mapping[str, str]) -> dict[str, str]:
    """`base` with the reproducible mode's caps set."""
    return {**base, **REPRODUCIBLE_ENV}


def unsupported() -> str | None:
    """Why this machine cannot run the reproducible mode at all; None where it can."""
    missing = [flag for flag in REQUIRED_FLAGS if flag not in cpu()["flags"]]
    if platform.machine() not in ("x86_64", "AMD64"):
        return f"the capped kernels are x86-64's; this is {platform.machine()}"
    if missing:
        return f"the CPU lacks {', '.join(missing)}, which the capped kernels need"
    return None


def reproducible_problems() -> list[str]:
    """Why the reproducible mode is not in force in this process (an empty list: it is)."""
    problems = [f"{name}={os.environ.get(name)!s} instead of {value}" for name, value in REPRODUCIBLE_ENV.items()
                if os.environ.get(name) != value]
    reason = unsupported()
    if reason is not None:
        problems.append(reason)
    torch = sys.modules.get("torch")
    if not problems and torch is not None and torch.backends.cpu.get_cpu_capability() != "AVX2":
        # ATen read its variable when torch loaded: set after the import, it did not take effect.
        problems.append(f"torch was loaded before the variables were set (ATen runs "
                        f"{torch.backends.cpu.get_cpu_capability()})")
    return problems


def check_reproducible() -> None:
    """Raise `KernelError` unless the reproducible mode is in force in this process."""
    problems = reproducible_problems()
    if problems:
        caps = " ".join(f"{name}={value}" for name, value in REPRODUCIBLE_ENV.items())
        raise KernelError(f"the reproducible mode is not in force ({'; '.join(problems)}): the qrkit commands' "
                          f"--reproducible sets it, or start Python with {caps}")


def check_precision(precision: str, device: str) -> None:
    """bfloat16 on a CPU needs AVX512-BF16 or AMX: without them oneDNN has no bfloat16 LSTM, and its
    convolutions emulate bfloat16 more slowly than float32 runs."""
    if precision == "bfloat16" and device == "cpu":
        flags = cpu()["flags"]
        if "avx512_bf16" not in flags and "amx_bf16" not in flags:
            raise KernelError(f"precision bfloat16 needs a CPU with AVX512-BF16 or AMX; this one "
                              f"({cpu()['model']}) has neither: use float32")

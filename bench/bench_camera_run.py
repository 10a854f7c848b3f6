"""What a 435000-step `paper` run costs on this machine: env steps/s of the real training loop with one
and two torch threads, float32 and bfloat16, each against one thread in float32 measured in the same run.

Each variant is `qrkit train --preset paper` for --steps steps in a fresh process (seed 0, so every
variant drives the same episodes until their numbers part); its rate is the steps from the first log row at or
after --skip to the end over the time they took (a row's steps/s is its mean since the process started).
The default times steps 42000-46000, with the replay full at its 40000 rows as it is for most of a run;
`--steps 6000 --skip 2000` times the start. A 435000-step run is the full-pool rate extrapolated. Run it on an
idle box: another training halves every row.

    python bench/bench_camera_run.py [--steps 46000] [--skip 42000] [--variants 1:float32 2:float32 1:bfloat16]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from qrkit.kernels import cpu

RUN_STEPS = 435000
"""Table III's training steps."""


class Refused(Exception):
    """qrkit train refused the variant (bfloat16 on a CPU without AVX512-BF16 or AMX); its one line."""


def rate(out: Path, steps: int, skip: int, threads: int, precision: str) -> float:
    """Mean env steps/s of the log's rows after `skip`, training in a fresh process."""
    qrkit = Path(sys.executable).with_name("qrkit")
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    done = subprocess.run([str(qrkit), "train", "--out", str(out), "--preset", "paper", "--seed", "0",
                           "--steps", str(steps), "--threads", str(threads), "--precision", precision],
                          env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise Refused(done.stderr.strip().splitlines()[-1] if done.stderr.strip() else f"exit {done.returncode}")
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    # a row's steps_per_s is the mean since the process started, so a row's time is step / steps_per_s
    times = {row["step"]: row["step"] / row["steps_per_s"] for row in rows if row.get("kind") == "train"}
    first = min((step for step in times if step >= skip), default=None)
    if first is None or first == steps:
        raise SystemExit(f"no log row at or after step {skip} before step {steps}: give more --steps")
    return (steps - first) / (times[steps] - times[first])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=46000, help="env steps per variant")
    parser.add_argument("--skip", type=int, default=42000, help="steps left out of the rate")
    parser.add_argument("--variants", nargs="+", default=["1:float32", "2:float32", "1:bfloat16", "2:bfloat16"],
                        help="THREADS:PRECISION, the first is the baseline")
    args = parser.parse_args()
    variants = [(int(threads), precision) for threads, precision in (v.split(":") for v in args.variants)]
    load = os.getloadavg()[0]
    print(f"paper training loop: {args.steps} steps per variant, rate after step {args.skip}; {cpu()['model']}, "
          f"load average {load:.1f} on {os.cpu_count()} cores at the start")
    base = None
    with tempfile.TemporaryDirectory() as tmp:
        for k, (threads, precision) in enumerate(variants):
            name = f"  {threads} thread{'s' if threads > 1 else ' '} {precision:<9}"
            try:
                steps_per_s = rate(Path(tmp) / str(k), args.steps, args.skip, threads, precision)
            except Refused as exc:
                if base is None:
                    raise SystemExit(f"the baseline ({threads} threads, {precision}) did not run: {exc}") from None
                print(f"{name} not run: {exc}")
                continue
            base = base or steps_per_s
            print(f"{name} {steps_per_s:6.1f} env steps/s   ratio {steps_per_s / base:4.2f}   "
                  f"{RUN_STEPS} steps in {RUN_STEPS / steps_per_s / 3600:4.1f} h")


if __name__ == "__main__":
    main()

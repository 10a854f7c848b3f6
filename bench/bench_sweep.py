"""`qrkit sweep run`: cells per hour with `--backend ray` against `--backend local`, same sweep, one run.

Both backends run the same small sweep (the `fast` preset, 2 algorithms × SEEDS seeds, STEPS steps,
evaluated on EPISODES worlds) into fresh folders, back to back, with the same number of workers, so
the ratio is measured under the same machine load. Start-up is included (a local Ray instance, spawned
workers, imports): it is what a user waits for. Both must give the same report.

    python bench/bench_sweep.py [--steps 3000] [--seeds 3] [--episodes 20] [--workers 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from qrkit.sweep.report import sweep_report
from qrkit.sweep.runner import run_sweep
from qrkit.sweep.spec import cells, resolve_spec


def timed(spec, root: Path, backend: str, workers: int) -> float:
    start = time.perf_counter()
    run_sweep(spec, root, backend=backend, workers=workers)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="training steps per cell")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per cell")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    spec = resolve_spec({"task": {"preset": "fast"}, "steps": args.steps, "algorithms": ["d3qn", "qr-d3qn"],
                         "seeds": {"start": 0, "count": args.seeds},
                         "eval": {"episodes": args.episodes, "seed": 1000}}, Path("."))
    count = len(cells(spec))
    with tempfile.TemporaryDirectory() as folder:
        local_s = timed(spec, Path(folder) / "local", "local", args.workers)
        ray_s = timed(spec, Path(folder) / "ray", "ray", args.workers)
        same = sweep_report(Path(folder) / "local") == sweep_report(Path(folder) / "ray")
    print(f"sweep: {count} cells (fast preset, {args.steps} steps, {args.episodes} eval episodes), "
          f"{args.workers} workers")
    print(f"local: {count / local_s * 3600:7.1f} cells/h ({local_s:.1f} s)")
    print(f"ray:   {count / ray_s * 3600:7.1f} cells/h ({ray_s:.1f} s)")
    print(f"ray / local: {local_s / ray_s:.2f}x (goal >= 0.9); reports identical: {same}")


if __name__ == "__main__":
    main()

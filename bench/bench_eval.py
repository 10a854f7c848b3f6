"""`qrkit eval --workers`: episodes/s with 1 and 2 worker processes, and that both give the same results.

Both runs evaluate the same policies on the same worlds back to back in this process, so the ratio
is measured under the same machine load. Worker start-up (spawning, importing, loading the
checkpoint) is included: it is what a user waits for.

    python bench/bench_eval.py [--episodes 24] [--preset paper] [--policies scripted random]
"""

from __future__ import annotations

import argparse
import time

from qrkit.eval import evaluate
from qrkit.train.config import task_preset


def timed(config, policies, episodes, workers):
    start = time.perf_counter()
    evaluations = evaluate(config, policies, episodes, seed=0, workers=workers)
    return time.perf_counter() - start, evaluations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=24, help="episodes per policy")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--policies", nargs="+", default=["scripted", "random"])
    args = parser.parse_args()
    config = task_preset(args.preset)
    total = args.episodes * len(args.policies)
    one_s, one = timed(config, args.policies, args.episodes, 1)
    two_s, two = timed(config, args.policies, args.episodes, 2)
    same = all([r.to_dict() for r in a.results] == [r.to_dict() for r in b.results] for a, b in zip(one, two))
    steps = sum(a.steps_run for a in one)
    print(f"eval of {', '.join(args.policies)} on the {args.preset} preset: {total} episodes, {steps} steps")
    print(f"1 worker:  {total / one_s:6.2f} episodes/s ({one_s:.1f} s)")
    print(f"2 workers: {total / two_s:6.2f} episodes/s ({two_s:.1f} s)")
    print(f"2 workers / 1 worker: {one_s / two_s:.2f}x; results identical: {same}")


if __name__ == "__main__":
    main()

"""Logging and reading costs, each against its baseline measured in the same run.

- record: steps/s of `record_dataset` (env + policy + MCAP writing + fsync) against the same
  policy on the same seeded episodes without logging; goal >= 0.8.
- read: transitions/s of `read_episode(path, TRANSITION_TOPICS).transitions(4)` against plain `mcap` iteration of
  every message of the same files (no decoding); goal >= 0.7.

    python bench/bench_log.py [--episodes 20] [--preset paper] [--repeats 3]
"""

from __future__ import annotations

import argparse
import math
import shutil
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

from qrkit.eval import run_episode
from qrkit.log.reader import TRANSITION_TOPICS, read_episode
from qrkit.rollout.policies import ScriptedPolicy
from qrkit.rollout.record import record_dataset
from qrkit.seeding import episode_seed
from qrkit.sim import NavEnv
from qrkit.train.config import task_preset


def time_plain(config, episodes: int, seed: int) -> tuple[float, int]:
    env, policy = NavEnv(config), ScriptedPolicy(config)
    start = time.perf_counter()
    steps = sum(run_episode(env, policy, episode_seed(seed, k)).steps for k in range(episodes))
    elapsed = time.perf_counter() - start
    env.close()
    return elapsed, steps


def time_record(config, episodes: int, seed: int, root: Path) -> tuple[float, int]:
    shutil.rmtree(root, ignore_errors=True)
    start = time.perf_counter()
    rows = record_dataset(root, config, episodes=episodes, seed=seed, policy="scripted")
    return time.perf_counter() - start, sum(row["steps"] for row in rows)


def time_plain_read(files: list[Path]) -> tuple[float, int]:
    start = time.perf_counter()
    messages = 0
    for path in files:
        with path.open("rb") as stream:
            for _ in make_reader(stream).iter_messages(log_time_order=False):
                messages += 1
    return time.perf_counter() - start, messages


def time_reader(files: list[Path], frame_stack: int) -> tuple[float, int]:
    start = time.perf_counter()
    transitions = sum(len(read_episode(path, TRANSITION_TOPICS).transitions(frame_stack)) for path in files)
    return time.perf_counter() - start, transitions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--repeats", type=int, default=3, help="alternating rounds; the best of each is kept")
    args = parser.parse_args()
    config = task_preset(args.preset)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "dataset"
        best = {"plain": math.inf, "record": math.inf, "iterate": math.inf, "read": math.inf}
        for _ in range(args.repeats):
            seconds, steps = time_plain(config, args.episodes, seed=0)
            best["plain"] = min(best["plain"], seconds / steps)
            seconds, steps = time_record(config, args.episodes, 0, root)
            best["record"] = min(best["record"], seconds / steps)
            files = sorted((root / "data").glob("*.mcap"))
            seconds, messages = time_plain_read(files)
            seconds_read, transitions = time_reader(files, config.camera.frame_stack)
            best["iterate"] = min(best["iterate"], seconds / transitions)  # per transition's messages
            best["read"] = min(best["read"], seconds_read / transitions)
        size = sum(p.stat().st_size for p in files)
    print(f"preset {args.preset}: {args.episodes} scripted episodes, {steps} steps, {len(files)} files, "
          f"{size / 1e6:.1f} MB ({size / steps / 1e3:.1f} kB/step); best of {args.repeats} rounds")
    print(f"  env + policy, no logging: {1 / best['plain']:8.0f} steps/s")
    print(f"  record_dataset:           {1 / best['record']:8.0f} steps/s")
    print(f"  ratio record / env: {best['plain'] / best['record']:.2f}  (goal >= 0.8)")
    print(f"  plain mcap iteration:     {1 / best['iterate']:8.0f} transitions/s ({messages} messages)")
    print(f"  reader transitions:       {1 / best['read']:8.0f} transitions/s")
    print(f"  ratio reader / mcap: {best['iterate'] / best['read']:.2f}  (goal >= 0.7)")


if __name__ == "__main__":
    main()

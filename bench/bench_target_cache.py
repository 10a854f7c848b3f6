"""What the target cache (qrkit.agents.target_cache) serves and saves once the paper's pool is full.

The `paper-literal` agent (qr-d3qn, camera + lidar, 30 quantiles, batch 32, target sync every 800 updates) on a
replay filled to Table III's 40000 transitions of synthetic data, for one whole target period of
updates (sample + update + priorities, as the training loop does them) from a fresh sync: the
fraction of s′ rows the cache served and the updates/s against the same period with the cache off
(limit 0: every s′ through the target network), in the same run, uniform and prioritized replay.
Early in a run the pool is small and draws repeat far more often; bench_agent.py's training-loop
benchmark shows that end.

    python bench/bench_target_cache.py [--transitions 40000] [--updates 800] [--repeats 2]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import torch
from bench_agent import fill_synthetic, machine_load  # bench/ is on sys.path

from qrkit.agents.agent import Agent, build_replay
from qrkit.agents.target_cache import TargetCache
from qrkit.malloc import keep_freed_memory
from qrkit.train.config import train_preset


def period(per: bool, cached: bool, transitions: int, updates: int) -> tuple[float, float]:
    """Seconds per update over `updates` updates after a sync, and the cache's hit fraction."""
    config = train_preset("paper-literal")  # its target period is 800 updates, as the `paper` preset's
    config.agent.per, config.agent.replay_size = per, transitions
    agent = Agent(config.agent, config.sim, seed=0)
    if not cached:
        agent.target_cache = TargetCache(limit=0)
    replay = build_replay(config.agent, config.sim, seed=0)
    fill_synthetic(replay, transitions + config.sim.camera.frame_stack, config.sim, seed=0)

    def run(count: int) -> None:
        for _ in range(count):
            batch = replay.sample(config.agent.batch_size, beta=0.4)
            priorities = agent.update(batch, config.agent.gamma).priorities
            replay.update_priorities(batch.indices, priorities)

    run(10)  # warm-up: oneDNN builds its kernels on first use
    agent.sync_target()
    lookups, hits = agent.target_cache.lookups, agent.target_cache.hits
    start = time.perf_counter()
    run(updates)
    seconds = (time.perf_counter() - start) / updates
    return seconds, (agent.target_cache.hits - hits) / max(agent.target_cache.lookups - lookups, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--transitions", type=int, default=40000, help="replay fill (Table III: 40000)")
    parser.add_argument("--updates", type=int, default=800, help="updates after a sync (Table III: 800)")
    parser.add_argument("--repeats", type=int, default=2, help="alternating rounds; the best of each is kept")
    args = parser.parse_args()
    sys.stdout.reconfigure(line_buffering=True)
    keep_freed_memory()  # as the training loop runs
    load = os.getloadavg()[0]
    print(f"target cache: paper-literal agent, replay of {args.transitions} synthetic transitions, {args.updates} "
          f"updates after a target sync, best of {args.repeats} rounds; {torch.get_num_threads()} torch threads; "
          f"{machine_load(load)}")
    for per in (False, True):
        off = on = math.inf
        for _ in range(args.repeats):  # alternating, the best of each: this machine's load drifts
            off = min(off, period(per, False, args.transitions, args.updates)[0])
            seconds, hits = period(per, True, args.transitions, args.updates)
            on = min(on, seconds)
        print(f"  {'PER' if per else 'uniform':<8} rows served by the cache {hits:4.0%}; {1 / on:5.1f} updates/s "
              f"against {1 / off:5.1f} without it: ratio {off / on:.2f}")
    print(f"  load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()

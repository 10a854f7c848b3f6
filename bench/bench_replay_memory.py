"""Memory of the paper preset's replay, filled, against storing both 4-frame stacks per transition.

Allocates the replay the paper agent config describes (40000 transitions, camera frames, PER),
writes every slot with synthetic episodes (so every page is touched), and reports `replay.nbytes`
and this process's RSS growth (current RSS via psutil when installed, and the peak: VmHWM, or
ru_maxrss off Linux) next to the naive layout's size, computed and not allocated: capacity × 2
stacks × S × H × W bytes. Goal <= 0.5 GB. Run it in its own interpreter (bench_agent.py does):
the peak is the process's, so anything run before it in the same process would hide the growth.

    python bench/bench_replay_memory.py [--capacity 40000]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

from qrkit.agents.agent import build_replay
from qrkit.train.config import train_preset

GOAL_BYTES = 0.5e9


def current_rss() -> int | None:
    try:
        import psutil
    except ImportError:
        return None
    return psutil.Process().memory_info().rss


def peak_rss() -> tuple[int, str]:
    """This process's peak RSS in bytes, and where it comes from.

    Linux: VmHWM of /proc/self/status, the high-water mark of this program's own memory. Not
    ru_maxrss: across fork + exec Linux carries the parent's peak into it, so in a child of a
    big process the replay's growth would not show.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024, "VmHWM"
    except OSError:
        pass
    scale = 1 if sys.platform == "darwin" else 1024  # ru_maxrss: bytes on macOS, KiB on Linux
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale, "ru_maxrss"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capacity", type=int, default=None, help="replay transitions (default: the preset's)")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_agent import fill_synthetic

    config = train_preset("paper")
    if args.capacity:
        config.agent.replay_size = args.capacity
    sim, agent_cfg = config.sim, config.agent
    cam = sim.camera
    # Synthetic episodes come from a small generator buffer, freed after each one: warm it up
    # once so its first allocation is not counted as the replay's.
    scratch = build_replay(agent_cfg.__class__(replay_size=64, observation=agent_cfg.observation), sim, seed=0)
    fill_synthetic(scratch, scratch.slots, sim, seed=1)
    del scratch
    rss_before, (peak_before, _) = current_rss(), peak_rss()

    start = time.perf_counter()
    replay = build_replay(agent_cfg, sim, seed=0)
    transitions = fill_synthetic(replay, replay.slots, sim, seed=0)  # every slot written once
    seconds = time.perf_counter() - start
    rss_after, (peak_after, peak_source) = current_rss(), peak_rss()

    naive = agent_cfg.replay_size * 2 * cam.frame_stack * cam.height * cam.width
    print(f"memory: paper replay, capacity {agent_cfg.replay_size} transitions ({replay.slots} slots), "
          f"{agent_cfg.observation}, PER={agent_cfg.per}; filled with {transitions} synthetic transitions "
          f"in {seconds:.1f} s, every slot written; {len(replay)} sampleable")
    print(f"  naive (both {cam.frame_stack}-frame stacks per transition, frames only, computed): "
          f"{naive / 1e9:6.3f} GB")
    print(f"  replay.nbytes:                {replay.nbytes / 1e9:6.3f} GB   ratio replay / naive: "
          f"{replay.nbytes / naive:.3f}  (goal <= 0.5 GB: {'met' if replay.nbytes <= GOAL_BYTES else 'MISSED'})")
    if rss_before is not None:
        grown = rss_after - rss_before
        print(f"  RSS growth (psutil):          {grown / 1e9:6.3f} GB   ratio RSS growth / naive: {grown / naive:.3f}  "
              f"(goal <= 0.5 GB: {'met' if grown <= GOAL_BYTES else 'MISSED'})")
    grown_peak = peak_after - peak_before
    print(f"  {f'peak RSS growth ({peak_source}):':<30}{grown_peak / 1e9:6.3f} GB   "
          f"ratio peak growth / naive: {grown_peak / naive:.3f}  (goal <= 0.5 GB: "
          f"{'met' if grown_peak <= GOAL_BYTES else 'MISSED'})")


if __name__ == "__main__":
    main()

"""Where each policy of a `qrkit eval` report spends its steps on the episodes it succeeds in: how far each
step drives (a full-speed step, a half-speed one, a turn in place, or other: the last step, cut short
at the goal ring), the turns in place before its first move
and after it, and its route against the shortest one (the straight line less the goal radius). A round that
succeeds takes route / pace steps, so these say what keeps its rounds in a step budget below the ceiling of
full speed on the shortest route, which the last column gives.

    python results/steps.py REPORT.json...
"""

from __future__ import annotations

import sys

import numpy as np

from qrkit.eval.report import read_report

BUDGET = 6000
STILL = 1e-3  # metres: a step that moved less turned in place (or stood)


def main(paths: list[str]) -> None:
    for path in paths:
        report = read_report(path)
        robot = report.config["robot"]
        full = max(v for v, _ in robot["actions"]) * robot["control_period"]  # metres a full-speed step drives
        print(f"{path} (a full-speed step drives {full:g} m)")
        print("  policy: successes; share of their steps that drove a full step, half of one, none (in place), "
              "other; turns in place before the first move, after it (per success); route, shortest (m); "
              f"steps per success; rounds in {BUDGET} steps at full speed on the shortest route")
        for name in report.names:
            successes = [e for e in report.per_episode[name] if e.success]
            if not successes:
                print(f"  {name}: no successes")
                continue
            driven = [np.hypot(*np.diff(np.asarray(e.path)[:, :2], axis=0).T) for e in successes]
            every = np.concatenate(driven)
            # an arc's chord is a little shorter than its length (0.99 of it at the sharpest full-speed turn)
            shares = [every >= 0.95 * full, np.abs(every - full / 2) <= 0.05 * full, every < STILL]
            other = ~np.logical_or.reduce(shares)
            before = np.mean([np.argmax(d >= STILL) if (d >= STILL).any() else len(d) for d in driven])
            in_place = np.mean([(d < STILL).sum() for d in driven]) - before
            shortest = np.mean([e.shortest_path_length for e in successes])
            route = np.mean([e.path_length for e in successes])
            share = ", ".join(f"{mask.mean():.1%}" for mask in (*shares, other))
            print(f"  {name}: {len(successes)}; {share}; {before:.2f}, {in_place:.2f}; "
                  f"{route:.2f}, {shortest:.2f}; {every.size / len(successes):.1f}; "
                  f"{BUDGET / (shortest / full):.0f}")


if __name__ == "__main__":
    main(sys.argv[1:])

"""What each policy of a `qrkit eval` report does when it times out: over the last 50 steps of each
timeout, does it stand still (no motion at all), turn in place (heading changes, position does not),
or drive?

    python results/timeouts.py REPORT.json...
"""

from __future__ import annotations

import sys

import numpy as np

from qrkit.eval.report import read_report

TAIL = 50


def main(paths: list[str]) -> None:
    for path in paths:
        report = read_report(path)
        print(path)
        for name in report.names:
            episodes = report.per_episode[name]
            counts = {"still": 0, "turning in place": 0, "driving": 0}
            for episode in episodes:
                if episode.outcome != "timeout":
                    continue
                tail = np.asarray(episode.path)[-TAIL:]
                moved = np.hypot(*np.diff(tail[:, :2], axis=0).T).sum()
                turned = np.abs(np.diff(np.unwrap(tail[:, 2]))).sum()
                counts["driving" if moved > 1e-9 else "turning in place" if turned > 1e-9 else "still"] += 1
            timeouts = sum(counts.values())
            detail = ", ".join(f"{name} {count}" for name, count in counts.items())
            print(f"  {name}: {timeouts} timeouts of {len(episodes)} episodes; last {TAIL} steps: {detail}")


if __name__ == "__main__":
    main(sys.argv[1:])

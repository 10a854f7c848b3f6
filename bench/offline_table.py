"""The learning-from-logs table of docs/results.md: each regime × objective over its training seeds, greedy on the
200 test worlds, beside the behaviour policy and the online agent, with the normalised score (0 random, 100 the
online agent) and 95 % bootstrap intervals over seeds (`qrkit.sweep.stats`).

    python bench/offline_table.py collect RUNS_DIR results/offline-fast   # runs and their eval reports → files
    python bench/offline_table.py report results/offline-fast             # the table, from the committed files

`collect` keeps, of each run RUNS_DIR/runs/NAME (with NAME.eval.json beside it), its evaluation curve (the rows
of kind 'eval' of its metrics.jsonl) and its test aggregate, in OUT/trained/NAME.json; of RUNS_DIR/baselines.json
the baselines' aggregates.
NAME is REGIME-OBJECTIVE[-VARIANT]-sSEED (`VARIANTS`, or aALPHA). `report` prints the table that docs/results.md shows.
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from qrkit.sweep.stats import bootstrap_interval, mean

NAME = re.compile(r"(?P<regime>.+)-(?P<objective>td|cql|bc)(?:-(?P<variant>a[0-9.]+|noper|lr1e4))?-s(?P<seed>\d+)")
VARIANTS = {"noper": "no PER", "lr1e4": "lr 1e-4"}
"""What a run changed from the preset besides its objective: aALPHA is CQL's α (1 otherwise)."""
REGIMES = {"random": "random policy", "scripted": "scripted driver", "online-s0-data": "online run's replay"}
BEHAVIOUR = {"random": "random", "scripted": "scripted", "online-s0-data": "online-s0"}
RATES = ("success_rate", "collision_rate", "loop_rate")
TRAINED = "trained"
"""The folder of one file per run: not `runs`, which .gitignore keeps for the demo's outputs."""


def collect(runs: Path, out: Path) -> None:
    (out / TRAINED).mkdir(parents=True, exist_ok=True)
    baselines = json.loads((runs / "baselines.json").read_text())
    (out / "baselines.json").write_text(json.dumps({"seed": baselines["seed"], "aggregate": baselines["aggregate"]},
                                                   indent=1, sort_keys=True) + "\n")
    for report in sorted((runs / "runs").glob("*.eval.json")):
        name = report.name.removesuffix(".eval.json")
        [aggregate] = json.loads(report.read_text())["aggregate"].values()
        rows = [json.loads(line) for line in (runs / "runs" / name / "metrics.jsonl").read_text().splitlines()]
        curve = [{key: row[key] for key in ("step", "episodes", "seed", *RATES)} for row in rows
                 if row["kind"] == "eval"]
        (out / TRAINED / f"{name}.json").write_text(json.dumps({"test": aggregate, "curve": curve}, indent=1,
                                                              sort_keys=True) + "\n")


def report(folder: Path) -> str:
    baselines = json.loads((folder / "baselines.json").read_text())["aggregate"]
    low, high = baselines["random"]["success_rate"], baselines["online-s0"]["success_rate"]
    cells: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for path in sorted((folder / TRAINED).glob("*.json")):
        match = NAME.fullmatch(path.stem)
        assert match is not None, path
        cells[match["regime"], match["objective"], match["variant"] or ""].append(json.loads(path.read_text()))
    lines = [f"greedy on 200 test worlds (seed 1000); score: 0 = random ({low:.1%}), 100 = the online agent "
             f"({high:.1%}); [95 % bootstrap interval over seeds]",
             f"{'logs':<20} {'objective':<20} {'seeds':>5} {'success':>8} {'interval':>16} {'score':>6} "
             f"{'collisions':>10} {'loops':>6}  {'behaviour':>9}"]
    for regime, title in REGIMES.items():
        behaviour = baselines[BEHAVIOUR[regime]]["success_rate"]
        for objective in ("td", "cql", "bc"):
            for variant in sorted({v for (r, o, v) in cells if r == regime and o == objective}, key=_order):
                runs = cells[regime, objective, variant]
                success = np.array([run["test"]["success_rate"] for run in runs])
                interval = bootstrap_interval(success, mean)
                shown = "-" if interval is None else f"[{interval[0]:.1%}, {interval[1]:.1%}]"
                label = objective + _variant(objective, variant)
                rates = {key: np.mean([run["test"][key] for run in runs]) for key in RATES}
                lines.append(f"{title:<20} {label:<20} {len(runs):>5} {success.mean():>8.1%} {shown:>16} "
                             f"{100 * (success.mean() - low) / (high - low):>6.1f} {rates['collision_rate']:>10.1%} "
                             f"{rates['loop_rate']:>6.1%}  {behaviour:>9.1%}")
    return "\n".join(lines)


def _variant(objective: str, variant: str) -> str:
    alpha = variant[1:] if variant.startswith("a") else "1"
    return (f" α {alpha}" if objective == "cql" else "") + (f", {VARIANTS[variant]}" if variant in VARIANTS else "")


def _order(variant: str) -> tuple[int, float, str]:
    """The preset's own first, then α ascending, then the other variants."""
    if variant.startswith("a"):
        return 1, float(variant[1:]), ""
    return (0, 0.0, "") if not variant else (2, 0.0, variant)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    gather = commands.add_parser("collect")
    gather.add_argument("runs", type=Path)
    gather.add_argument("out", type=Path)
    show = commands.add_parser("report")
    show.add_argument("folder", type=Path)
    args = parser.parse_args()
    if args.command == "collect":
        collect(args.runs, args.out)
    else:
        print(report(args.folder))


if __name__ == "__main__":
    main()

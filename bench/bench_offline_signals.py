"""Which offline signal ranks checkpoints as the sim does: Spearman's rank correlation, over the checkpoints of
offline runs, between each signal that needs no sim and the checkpoint's success on held-out worlds.

Each run must have evaluated itself while it trained (`eval_episodes`, rows of kind 'eval') and kept the
checkpoints of those steps (`keep_checkpoints: 0`). The signals are computed here on held-out logs (`--dataset`,
transitions no run trained on): the TD error, the share of logged actions taken greedily and the initial-state
value (`Agent.held_out`, what `--validation` logs while training), and the mean Q(s, a) (`qrkit probe`).

    python bench/bench_offline_signals.py RUN... --dataset HELD_OUT [--states 2048]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from qrkit.train.probe import probe_checkpoint

SIGNALS = ("td_error", "action_agreement", "initial_value", "q_mean")


def spearman(x: list[float], y: list[float]) -> float:
    """Spearman's ρ: Pearson's correlation of the ranks, ties given their mean rank."""
    def ranks(values: list[float]) -> np.ndarray:
        values_ = np.asarray(values, np.float64)
        order = values_.argsort(kind="stable")
        rank = np.empty(len(values_))
        rank[order] = np.arange(len(values_))
        for value in np.unique(values_):  # ties share their mean rank
            rank[values_ == value] = rank[values_ == value].mean()
        return rank

    rx, ry = ranks(x), ranks(y)
    return float(np.corrcoef(rx, ry)[0, 1])


def checkpoints(run: Path) -> list[tuple[int, float, Path]]:
    """(step, success rate on the held-out worlds, checkpoint) for each evaluation whose checkpoint is kept."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    found = []
    for row in rows:
        path = run / "checkpoints" / f"step_{row['step']:09d}.pt"
        if row["kind"] == "eval" and path.is_file():
            found.append((row["step"], row["success_rate"], path))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--dataset", required=True, type=Path, help="held-out logs")
    parser.add_argument("--states", type=int, default=2048)
    args = parser.parse_args()
    points: list[dict] = []
    for run in args.runs:
        for step, success, path in checkpoints(run):
            report = probe_checkpoint(path, dataset=args.dataset, states=args.states, seed=0)
            assert report.held_out is not None  # a full checkpoint
            points.append({"run": run.name, "step": step, "success": success, "q_mean": report.q_mean,
                           **report.held_out})
            print(f"{run.name:<28} {step:>6}  success {success:6.1%}  " + "  ".join(
                f"{name} {points[-1][name]:.3g}" for name in SIGNALS if points[-1][name] is not None), flush=True)
    print(f"\n{len(points)} checkpoints of {len(args.runs)} runs; held-out logs {args.dataset} "
          f"({args.states} transitions drawn)")
    print(f"{'signal':<18} {'Spearman rho with success':>26} {'mean rho within a run':>22}")
    for name in SIGNALS:
        kept = [p for p in points if p[name] is not None]
        within = [spearman([p[name] for p in group], [p["success"] for p in group])
                  for run in args.runs for group in [[p for p in kept if p["run"] == run.name]]
                  if len(group) > 2 and len({p["success"] for p in group}) > 1]
        pooled = spearman([p[name] for p in kept], [p["success"] for p in kept])
        print(f"{name:<18} {pooled:>26.2f} {np.mean(within) if within else float('nan'):>22.2f}")


if __name__ == "__main__":
    main()

"""Learning, shown: a training preset's agent against random and scripted policies on held-out worlds.

Trains a preset (default `fast`: live, lidar + goal, small world), keeping every checkpoint, then
evaluates each checkpoint greedily on the same held-out evaluation worlds (`qrkit eval`'s seeds, a
stream the training worlds never use) next to the random and scripted baselines. Prints the learning
curve (steps → success rate, route length over successes). `--run DIR` evaluates a finished run's
checkpoints instead of training (e.g. one trained in the background with `qrkit train`).

    python bench/bench_learning.py [--preset fast] [--steps 30000] [--episodes 100] [--seed 0]
                                   [--out runs/bench-learning | --run DIR] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from qrkit.eval import evaluate, summarize
from qrkit.train.config import TRAIN_PRESETS, TrainConfig, train_preset
from qrkit.train.loop import train
from qrkit.train.run import RUN_CONFIG

EVAL_SEED = 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="fast", choices=list(TRAIN_PRESETS))
    parser.add_argument("--steps", type=int, default=None, help="training steps (default: the preset's)")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per point")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--algo", default=None)
    parser.add_argument("--out", default="runs/bench-learning")
    parser.add_argument("--run", default=None, help="evaluate this run folder's checkpoints; do not train")
    parser.add_argument("--workers", type=int, default=1, help="evaluation processes (same results for any)")
    args = parser.parse_args()
    if args.run is not None:
        out = Path(args.run)
        config = TrainConfig.from_dict(json.loads((out / RUN_CONFIG).read_text())["config"])
        print(f"evaluating the checkpoints of {out} ({config.agent.algo})")
    else:
        config = train_preset(args.preset)
        if args.steps:
            config.steps = args.steps
        if args.algo:
            config.agent.algo = args.algo
        config.keep_checkpoints = 0
        config.validate()
        out = Path(args.out)
        shutil.rmtree(out, ignore_errors=True)
        start = time.perf_counter()
        train(out, config, seed=args.seed)
        minutes = (time.perf_counter() - start) / 60
        print(f"trained {config.agent.algo} on the {args.preset} preset: {config.steps} steps in {minutes:.1f} min")

    def success(spec: str) -> dict:
        return summarize(evaluate(config.sim, [spec], args.episodes, EVAL_SEED, workers=args.workers)[0].evaluated)

    print(f"held-out evaluation: {args.episodes} episodes, eval seed {EVAL_SEED}")
    print(f"{'policy':<22} {'success':>8} {'collision':>9} {'timeout':>8} {'route m':>7}")
    rows = [("random", success("random")), ("scripted", success("scripted"))]
    for checkpoint in sorted((out / "checkpoints").glob("step_*.pt")):
        rows.append((f"{config.agent.algo} @ {int(checkpoint.stem.split('_')[1])}", success(str(checkpoint))))
    for name, s in rows:
        print(f"{name:<22} {s.success_rate:>8.0%} {s.collision_rate:>9.0%} {s.timeout_rate:>8.0%} "
              f"{s.mean_path_length or float('nan'):>7.2f}")  # route over successes


if __name__ == "__main__":
    main()

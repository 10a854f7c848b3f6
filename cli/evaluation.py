"""`qrkit eval` and `qrkit reward-audit`: policies on the same seeded worlds, and what the reward pays."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING

import click

from qrkit.config import SimConfig
from qrkit.parallel import MAX_WORKERS
from qrkit.rollout.metrics import MAX_STEP_BUDGET
from qrkit.rollout.policies import trained_task
from qrkit.seeding import MAX_SEED
from qrkit.train.config import DEFAULT_PRESET

from .common import config_options, reproducible_option
from .progress import Progress
from .tables import audit_table, summary_table

if TYPE_CHECKING:  # the library loads only when a command runs, so that --help stays fast
    from qrkit.rollout.metrics import EpisodeResult


@click.command("eval")
@click.argument("policies", nargs=-1, required=True, metavar="POLICY...")
@functools.partial(config_options, default=f"the first checkpoint's, else {DEFAULT_PRESET}")
@click.option("--episodes", type=click.IntRange(min=1), default=10, show_default=True,
              help="Episodes per policy.")
@click.option("--seed", type=click.IntRange(min=0, max=MAX_SEED), default=0, show_default=True,
              help="Base seed: episode k's world comes from (seed, k), the same for every policy; "
                   "also seeds the bootstrap.")
@click.option("--step-budget", type=click.IntRange(min=1, max=MAX_STEP_BUDGET), default=None, metavar="STEPS",
              help="Also the paper's rounds metric: drive STEPS steps back to back (a new world after each "
                   "round) and count rounds and goals (the paper: 6000).")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None, metavar="FILE.json",
              help="Write the full report: per_episode, aggregate, comparison, provenance (docs/eval-report.md).")
@click.option("--plot", "plot", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="Draw every policy's path on the first worlds (up to 4), like the paper's Fig. 5: a .png, or "
                   ".svg / .pdf for papers.")
@click.option("--record", "record_dir", type=click.Path(file_okay=False), default=None, metavar="DIR",
              help="Write each policy's evaluation episodes as a dataset DIR/<policy> (qrkit record's format; "
                   "agents add /qrkit/quantiles, their per-step return distributions).")
@click.option("--overwrite", is_flag=True, help="Replace an existing --out or --plot file (regular files only; "
              "never a link) and datasets already in the --record DIR.")
@click.option("--workers", type=click.IntRange(min=1, max=MAX_WORKERS), default=1, show_default=True,
              help="Parallel processes; results are identical for any number.")
@click.option("--epsilon", type=click.FloatRange(0, 1), default=0.0, show_default=True,
              help="Trained agents act ε-greedily: 0 is greedy; 0.05 is the protocol of Mnih et al. (2015), which "
                   "breaks the loops a greedy agent can lock into (the 'loop' column). Its draws are seeded by "
                   "each episode's seed; the logged quantiles stay the network's.")
@reproducible_option
def eval_command(policies: tuple[str, ...], config: SimConfig, episodes: int, seed: int, step_budget: int | None,
                 out: str | None, plot: str | None, record_dir: str | None, overwrite: bool, workers: int,
                 epsilon: float, reproducible: bool) -> None:
    """Run each POLICY (random, scripted, a checkpoint / run folder, greedy or --epsilon-greedy, or
    module:factory, a policy of one's own that factory(config) makes) on the same seeded worlds.

    Without --preset or --config the task is the one the first checkpoint was trained on (the
    paper's when every POLICY is built in). Prints success, collision and timeout rates, steps, route
    length and obstacle-avoidance path (over successes), SPL and return per policy. With two or more
    policies, every policy is compared with the first, paired by world: relative route length,
    avoidance path and rounds as the paper states them, with bootstrap 95% confidence intervals and a
    plain verdict.
    """
    from qrkit.errors import QrkitError
    from qrkit.eval import evaluate
    from qrkit.eval.plot import FORMATS as PLOT_FORMATS
    from qrkit.eval.report import build_report, write_report
    from qrkit.files import output_file

    # Checked before the evaluation runs: a bad path must not cost its hours.
    for option, path in (("--out", out), ("--plot", plot)):
        if path is not None:
            output_file(path, overwrite=overwrite, option=option)
    if plot is not None and Path(plot).suffix.lower() not in PLOT_FORMATS:
        raise QrkitError(f"--plot {plot}: give a .png, .svg or .pdf file")
    task = trained_task(list(policies)) if _task_not_chosen() else None
    if task is not None:
        trained, config = task
        click.echo(f"task: the one {trained} was trained on (choose another with --preset or --config)")
    with Progress("eval", episodes * len(policies), "episodes") as progress:
        def advance(name: str, result: EpisodeResult) -> None:
            assert progress.total is not None  # the bar was given its total above
            if progress.position >= progress.total:  # the rounds run goes on past the evaluation episodes
                progress.grow(progress.total + 1)
            progress.advance(f"{name}: {result.outcome} in {result.steps} steps")

        evaluations = evaluate(config, list(policies), episodes, seed, step_budget=step_budget, workers=workers,
                               record_dir=record_dir, overwrite=overwrite, epsilon=epsilon, on_episode=advance)
    report = build_report(config, evaluations, seed=seed, step_budget=step_budget, epsilon=epsilon)
    click.echo(summary_table(report))
    for comparison in report.comparison:
        click.echo(f"\n{comparison.policy} vs {comparison.baseline} (paired by world; 95% bootstrap CI):")
        for entry in comparison.metrics.values():
            click.echo(f"  {entry.verdict}  [{entry.paired} world{'' if entry.paired == 1 else 's'}]")
    if out is not None:
        write_report(out, report)
        click.echo(f"\nreport: {out}")
    if plot is not None:
        from qrkit.eval.plot import write_path_plot
        write_path_plot(plot, report, list(range(min(4, episodes))))
        click.echo(f"path plot: {plot}")
    if record_dir is not None:
        from qrkit.rollout.policies import policy_labels

        for label in policy_labels(list(policies)):
            click.echo(f"episodes: {record_dir}/{label}")


@click.command("reward-audit")
@config_options
@click.option("--episodes", type=click.IntRange(min=1, max=10000), default=30, show_default=True,
              help="Held-out worlds to drive (each driver drives every one; a paper world takes about 1 s).")
@click.option("--seed", type=click.IntRange(min=0, max=MAX_SEED), default=1000, show_default=True,
              help="Base seed of the worlds (as qrkit eval's: episode k is the world of (seed, k)).")
@click.option("--gamma", type=click.FloatRange(0, 1), default=0.99, show_default=True,
              help="Discount of the discounted return (Table III: 0.99).")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None, metavar="FILE.json",
              help="Also write the result, with the resolved config, as JSON (replacing FILE.json).")
def reward_audit_command(config: SimConfig, episodes: int, seed: int, gamma: float, out: str | None) -> None:
    """Does the task's reward pay for reaching the goal? Drive reference drivers on held-out worlds.

    Drivers: still (never moves), scripted (the lidar go-to-goal baseline), oracle-direct (a grid
    planner that sees the whole world and takes the shortest route keeping the body clear) and
    oracle-clear (the same planner detouring around the obstacle penalty zones). Prints each one's
    success rate, discounted and undiscounted return (over all episodes and over successes), the
    share of successes that earn less than standing still in open space (0), steps per success and
    obstacle charges per success, and the share of the floor under the obstacle penalty. A reward an
    agent can learn pays the scripted and oracle successes more than standing still.
    """
    from qrkit.eval.reward_audit import DRIVERS, audit_reward, write_audit
    from qrkit.files import output_file

    out_file = output_file(out, overwrite=True) if out is not None else None  # checked before the audit runs
    with Progress("reward-audit", episodes * len(DRIVERS), "episodes") as progress:
        result = audit_reward(config, episodes, seed, gamma, on_episode=lambda name, k: progress.advance(name))
    click.echo(audit_table(result))
    if out_file is not None:
        write_audit(out_file, result)
        click.echo(f"\nresult: {out_file}")


def _task_not_chosen() -> bool:
    """Neither --preset nor --config was given."""
    context = click.get_current_context()
    return all(context.get_parameter_source(name) is click.core.ParameterSource.DEFAULT
               for name in ("preset_name", "config_path"))

"""`qrkit`: simulate, record, train, evaluate and view QR-D3QN robot navigation."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

import qrkit
from qrkit.agents.config import ALGORITHMS, PRECISIONS
from qrkit.config import SimConfig, dump_config
from qrkit.rollout.metrics import MAX_STEP_BUDGET
from qrkit.rollout.policies import trained_task
from qrkit.seeding import MAX_SEED
from qrkit.train.config import DEFAULT_PRESET, DEVICES, PRESET_HELP, PRESET_NAMES

from .bags import import_command
from .common import QrkitGroup, config_options, reproducible_option, restart_reproducible
from .dataset import dataset
from .progress import Progress
from .sweep import sweep

if TYPE_CHECKING:  # the library loads only when a command runs, so that --help stays fast
    from qrkit.eval.reward_audit import AuditResult
    from qrkit.log.validate.reports import DatasetReport, EpisodeReport, TopicStats
    from qrkit.rollout.metrics import EpisodeResult
    from qrkit.train.summary import RunSummary


@click.group(cls=QrkitGroup, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(qrkit.__version__, "--version", prog_name="qrkit")
def cli() -> None:
    """Reproducible distributional-RL robot navigation (QR-D3QN, "Path planning of improved DQN
    based on quantile regression").

    A car with a camera and a 180° lidar drives to a goal among cube obstacles in a headless
    PyBullet world; one seed means the same world and the same run everywhere.
    """


@cli.command("config")
@click.option("--preset", "preset_name", type=click.Choice(PRESET_NAMES), default=None,
              help=f"The task (default: {DEFAULT_PRESET}); a training preset means the task it trains on. With "
                   "--training: the training preset, a task meaning Table III's agent on it.")
@click.option("--config", "config_path", metavar="FILE", default=None, type=click.Path(dir_okay=False),
              help="A YAML or JSON config file to resolve (a task config; with --training, a training config).")
@click.option("--training", is_flag=True,
              help="Print the training config (task under sim:, agent, steps, ...) that `train --config` takes, "
                   "instead of the task config that eval, record, view and import take.")
@click.option("--format", "fmt", type=click.Choice(["yaml", "json"]), default="yaml", show_default=True,
              help="Output format.")
def config_command(preset_name: str | None, config_path: str | None, training: bool, fmt: str) -> None:
    """Print a resolved config, every field filled in: edit it and pass it back with --config FILE.

    The task config (world, robot, sensors, reward) is what eval, record and import take; the training
    config (`--training`) holds a task under `sim:` with the agent and the budget, and is what train takes.
    """
    from qrkit.train.config import resolve_task, resolve_train_config

    if training:
        click.echo(dump_config(resolve_train_config(preset_name, config_path), fmt), nl=False)
    else:
        click.echo(dump_config(resolve_task(preset_name, config_path), fmt), nl=False)


@cli.command("eval")
@click.argument("policies", nargs=-1, required=True, metavar="POLICY...")
@config_options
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
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Parallel processes; results are identical for any number.")
@click.option("--epsilon", type=click.FloatRange(0, 1), default=0.0, show_default=True,
              help="Trained agents act ε-greedily: 0 is greedy; 0.05 is the protocol of Mnih et al. (2015), which "
                   "breaks the loops a greedy agent can lock into (the 'loop' column). Its draws are seeded by "
                   "each episode's seed; the logged quantiles stay the network's.")
@reproducible_option
def eval_command(policies: tuple[str, ...], config: SimConfig, episodes: int, seed: int, step_budget: int | None,
                 out: str | None, plot: str | None, record_dir: str | None, overwrite: bool, workers: int,
                 epsilon: float, reproducible: bool) -> None:
    """Run each POLICY (random, scripted, or a checkpoint / run folder, greedy or --epsilon-greedy) on the same
    seeded worlds.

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
    click.echo(_summary_table(report))
    for comparison in report["comparison"]:
        click.echo(f"\n{comparison['policy']} vs {comparison['baseline']} (paired by world; 95% bootstrap CI):")
        for entry in comparison["metrics"].values():
            click.echo(f"  {entry['verdict']}  [{entry['paired']} worlds]")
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


@cli.command("record")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), metavar="DIR",
              help="Dataset folder to write (meta/info.json, meta/episodes.jsonl, data/*.mcap).")
@click.option("--episodes", type=click.IntRange(min=1), default=10, show_default=True,
              help="Episodes the dataset should hold (with --resume: in total).")
@click.option("--seed", type=click.IntRange(min=0, max=MAX_SEED), default=0, show_default=True,
              help="Base seed: episode k uses a seed derived from (seed, k).")
@click.option("--policy", default="scripted", show_default=True, metavar="POLICY",
              help="Who drives: random, scripted, or a trained agent (a checkpoint file or run folder), greedy.")
@config_options
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Parallel processes; the files are the same for any number.")
@click.option("--resume", is_flag=True, help="Continue an interrupted recording in DIR.")
@click.option("--overwrite", is_flag=True, help="Replace the dataset in DIR.")
@reproducible_option
def record_command(out: str, episodes: int, seed: int, policy: str, config: SimConfig, workers: int, resume: bool,
                   overwrite: bool, reproducible: bool) -> None:
    """Record episodes as ROS 2 MCAP logs (one self-contained file per episode) in a dataset folder.

    Each file holds /camera/image, /camera/camera_info, /scan, /odom, /tf, /tf_static, /world (the
    scene as markers), /cmd_vel and /qrkit/step, all stamped with sim time: the same options give
    byte-identical files on any machine (a trained agent's, in the --reproducible mode: on any x86-64
    CPU with AVX2).
    """
    from qrkit.rollout.record import record_dataset

    outcomes: dict[str, int] = {}
    steps = 0
    with Progress("record", episodes, "episodes") as progress:
        def advance(row: dict[str, Any]) -> None:
            nonlocal steps
            steps += row["steps"]
            outcomes[row["outcome"]] = outcomes.get(row["outcome"], 0) + 1
            progress.advance(", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))

        rows = record_dataset(out, config, episodes=episodes, seed=seed, policy=policy, workers=workers,
                              resume=resume, overwrite=overwrite, on_episode=advance,
                              on_note=lambda note: click.echo(note, err=True))
    new = sum(outcomes.values())
    click.echo(f"{out}: {len(rows)} episodes ({new} new, {steps} steps), "
               f"success {sum(r['outcome'] == 'success' for r in rows) / len(rows):.0%}")


@cli.command("info")
@click.argument("path", type=click.Path(exists=True))
@click.option("--json", "as_json", is_flag=True, help="Print the full report as JSON.")
def info_command(path: str, as_json: bool) -> None:
    """Summarise and validate PATH: a dataset folder or one episode .mcap; or summarise a training
    run folder.

    A dataset or episode: episodes, steps, outcomes, sizes and topics, with CRCs, the summary and
    its statistics, timestamps, schemas and (for a dataset) each file's sha256 checked against the
    index; exits 1 when anything is wrong, naming the file and the problem. A run (qrkit train
    --out): steps done of its budget, its last checkpoint, how its episodes ended in each tenth of the
    budget, and its latest success rate, loss, mean Q and ε.
    """
    import json

    from qrkit.log.validate import DatasetReport, inspect_path
    from qrkit.train.run import is_run_dir

    if is_run_dir(Path(path)):
        from qrkit.train.summary import summarise_run

        summary = summarise_run(path)
        click.echo(json.dumps(summary.to_dict(), indent=2, allow_nan=False) if as_json else _run_summary(summary))
        return
    report = inspect_path(path)
    if as_json:
        click.echo(json.dumps(report.to_dict(), indent=2))
    else:
        click.echo(_dataset_summary(report) if isinstance(report, DatasetReport) else _episode_summary(report))
        if report.ok:
            click.echo("valid: magic, CRCs, summary, statistics, schemas, timestamps"
                       + (" and sha256 all check out" if isinstance(report, DatasetReport) else " all check out"))
        else:
            click.echo(f"INVALID: {len(report.problems)} problem(s)")
            for problem in report.problems:
                click.echo(f"  {problem}")
        for note in getattr(report, "notes", []):
            click.echo(f"note: {note}")
    if not report.ok:
        raise SystemExit(1)


def _run_summary(summary: RunSummary) -> str:
    checkpoint = summary.checkpoint or "none yet"
    if summary.checkpoint and not summary.checkpoint_present:
        checkpoint += " (missing)"
    total = sum(summary.outcomes.values())
    lines = [f"{summary.root}: qrkit training run, {summary.step} of {summary.steps} steps "
             f"({summary.step / summary.steps:.0%}), last checkpoint {checkpoint}",
             f"episodes: {total}" + (" (" + ", ".join(f"{name} {n}" for name, n in summary.outcomes.items()) + ")"
                                      if total else "")]
    names = sorted({name for stretch in summary.stretches for name in stretch.outcomes})
    if names:
        lines.append(f"{'steps':<24}{'episodes':>9}" + "".join(f"{name:>11}" for name in names))
        for stretch in summary.stretches:
            shares = "".join(f"{stretch.outcomes.get(name, 0) / stretch.episodes:>11.1%}" if stretch.episodes
                             else f"{'-':>11}" for name in names)
            lines.append(f"{f'{stretch.start}-{stretch.end}':<24}{stretch.episodes:>9}{shares}")
    if summary.latest:
        lines.append(f"latest (step {summary.latest['step']}): {_train_status(summary.latest)}")
    if summary.skipped:
        lines.append(f"note: {summary.skipped} rows of metrics.jsonl left out (not rows qrkit writes)")
    return "\n".join(lines)


def _dataset_summary(report: DatasetReport) -> str:
    rate = "n/a" if report.success_rate is None else f"{report.success_rate:.0%}"
    lines = [
        f"{report.root}: qrkit dataset, {report.episodes} episodes, {report.steps} steps, {report.bytes / 1e6:.2f} MB",
        "outcomes: " + ", ".join(f"{name} {count}" for name, count in report.outcomes.items())
        + f" (success rate {rate})",
    ]
    return "\n".join(lines + _topic_lines(report.topics))


def _episode_summary(report: EpisodeReport) -> str:
    size = "?" if report.size is None else f"{report.size / 1e3:.1f} kB"
    duration = "" if report.end_ns is None else f", {report.end_ns / 1e9:.1f} s sim time"
    lines = [
        f"{report.path}: episode {report.episode}, seed {report.episode_seed}, {report.steps} steps, "
        f"outcome {report.outcome}, {size}{duration}",
        f"profile {report.profile}, library {report.library}, {report.message_count} messages "
        f"in {report.chunk_count} chunks",
    ]
    return "\n".join(lines + _topic_lines(report.topics))


def _topic_lines(topics: dict[str, TopicStats]) -> list[str]:
    lines = ["topics:"]
    width = max((len(topic) for topic in topics), default=0)
    kind = max((len(stats.type) for stats in topics.values()), default=0)
    for topic, stats in topics.items():
        lines.append(f"  {topic:<{width}}  {stats.type:<{kind}}  {stats.message_encoding:<5} {stats.count:>7}")
    return lines


@cli.command("train")
@click.option("--out", required=True, type=click.Path(file_okay=False), metavar="RUN_DIR",
              help="Run folder: config.json, metrics.jsonl, checkpoints/ and a `last` pointer.")
@click.option("--preset", "preset_name", type=click.Choice(PRESET_NAMES), default=None,
              help=" ".join(f"{name}: {PRESET_HELP[name]}." for name in PRESET_NAMES)
              + f" Default: {DEFAULT_PRESET}.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), metavar="FILE", default=None,
              help="YAML or JSON training config (sim, agent, steps, …); keys left out keep the paper values.")
@click.option("--algo", type=click.Choice(list(ALGORITHMS)), default=None,
              help="Override the algorithm (d3qn is the paper's comparison).")
@click.option("--per/--no-per", default=None, help="Override prioritized replay.")
@click.option("--precision", type=click.Choice(list(PRECISIONS)), default=None,
              help="Override the network's arithmetic: bfloat16 runs the training loop about 1.1x faster on "
                   "CPUs with AMX or AVX512-BF16 (bench/bench_agent.py; more on recent GPUs), with other "
                   "numbers than float32 (the default).")
@click.option("--steps", type=click.IntRange(min=1), default=None, help="Override the number of env steps "
              "(with --offline: gradient updates).")
@click.option("--checkpoint-every", type=click.IntRange(min=1), default=None, help="Override the checkpoint interval.")
@click.option("--seed", type=click.IntRange(min=0, max=MAX_SEED), default=0, show_default=True,
              help="Seeds weights, exploration, "
              "replay sampling and the training worlds.")
@click.option("--dataset", "datasets", multiple=True, type=click.Path(exists=True, file_okay=False), metavar="DIR",
              help="Prefill the replay from a recorded dataset (repeatable).")
@click.option("--offline", is_flag=True, help="Train from the --dataset logs alone; never step the sim.")
@click.option("--record", "record_dir", type=click.Path(file_okay=False), default=None, metavar="DIR",
              help="Also write every live training episode to DIR as a dataset (qrkit record's format).")
@click.option("--resume", is_flag=True, help="Continue the run in RUN_DIR from its last checkpoint, exactly; with a "
              "larger --steps, extend a finished run.")
@click.option("--overwrite", is_flag=True, help="Replace the run in RUN_DIR (only a run folder, and only its own "
              "files).")
@click.option("--device", type=click.Choice(DEVICES), default="auto", show_default=True,
              help="auto: CUDA when available.")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="torch CPU threads. One per process is fastest where runs share the cores (two runs on "
                   "two cores); more only pay on an otherwise idle machine.")
@reproducible_option
def train_command(out: str, preset_name: str | None, config_path: str | None, algo: str | None, per: bool | None,
                  precision: str | None, steps: int | None, checkpoint_every: int | None, seed: int,
                  datasets: tuple[str, ...], offline: bool, record_dir: str | None, resume: bool, overwrite: bool,
                  device: str, threads: int, reproducible: bool) -> None:
    """Train a QR-D3QN-family agent, live in the sim or from recorded logs.

    Live training is ε-greedy in the sim; --dataset prefills the replay from logs recorded with
    `qrkit record`, and --offline learns from them alone. A run killed at any point continues with
    --resume exactly as if it had never stopped (same seed, CPU).
    """
    import torch

    from qrkit.train.config import resolve_device, resolve_train_config
    from qrkit.train.loop import train

    config = resolve_train_config(preset_name, config_path, {
        "agent.algo": algo, "agent.per": per, "agent.precision": precision, "steps": steps,
        "checkpoint_every": checkpoint_every, "reproducible": reproducible or None,
    })
    torch.set_num_threads(threads)
    device = resolve_device(device)
    last: dict = {}
    with Progress("train", config.steps, "steps") as progress:
        def report(row: dict[str, Any]) -> None:
            last.update(row)
            progress.update(row["step"], _train_status(row), rate=row["steps_per_s"])

        result = train(out, config, seed=seed, datasets=list(datasets), offline=offline, resume=resume,
                       overwrite=overwrite, record_dir=record_dir, device=device, on_progress=report,
                       on_note=lambda note: click.echo(note, err=True))
    status = f"; {_train_status(last)}, {last['steps_per_s']:.0f} steps/s" if last else ""
    done = result.state
    click.echo(f"{out}: {done.step} steps, {done.updates} updates, {done.episodes} episodes{status}; "
               f"last checkpoint in {out}/last")


def _train_status(row: dict) -> str:
    """success, loss, Q and ε of a `train` row, whichever it has; a value not yet known is '-'."""
    def shown(key: str, form: str) -> str:
        value = row.get(key)
        return "-" if value is None or value != value else format(value, form)

    parts = [f"success {shown('success_rate', '.0%')} (last 100 episodes)", f"loss {shown('loss', '.3g')}"]
    if "q_mean" in row:  # runs from before Q was logged lack it
        bound = row.get("q_bound")
        parts.append(f"Q {shown('q_mean', '.3g')}" + ("" if bound is None else
                     f" ({shown('q_above_bound', '.0%')} of rows above the bound {bound:.3g})"))
    if isinstance(row.get("feature_norm"), dict):  # the interval's last batch
        parts.append(f"dead units {shown('dead_units', '.0%')}, |features| "
                     + " ".join(f"{name} {value:.3g}" for name, value in row["feature_norm"].items()))
    if "epsilon" in row:  # offline runs have no ε
        parts.append(f"eps {shown('epsilon', '.2f')}")
    return ", ".join(parts)


@cli.command("reward-audit")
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
    click.echo(_audit_table(result))
    if out_file is not None:
        write_audit(out_file, result)
        click.echo(f"\nresult: {out_file}")


def _audit_table(result: AuditResult) -> str:
    reward, world = result.config.reward, result.config.world
    floor = result.penalised_floor
    lines = [
        f"reward audit: {result.episodes} held-out worlds (seed {result.seed}), gamma {result.gamma:g}",
        f"obstacle term {reward.obstacle_penalty:g} {reward.obstacle_mode} within {reward.obstacle_distance:g} m of "
        f"{'cubes and walls' if reward.walls_are_obstacles else 'cubes'}; {world.num_obstacles} cubes in "
        f"{world.size:g} m x {world.size:g} m",
        f"floor under the obstacle penalty: {floor['counted']:.0%} (cubes' zones {floor['cubes']:.0%}, "
        f"walls' {floor['walls']:.0%})",
        "",
    ]
    header = (f"{'driver':<14} {'success':>7} {'collision':>9} {'G':>7} {'R':>7} {'G | success':>11} "
              f"{'R | success':>11} {'G<0 | success':>13} {'steps':>6} {'charges':>7}")
    lines += [header, "-" * len(header)]
    for d in result.drivers:
        lines.append(
            f"{d.driver:<14} {d.success_rate:>7.0%} {d.collision_rate:>9.0%} {d.discounted_return:>7.2f} "
            f"{d.undiscounted_return:>7.2f} {_number(d.success_discounted_return, 11)} "
            f"{_number(d.success_undiscounted_return, 11)} {_percent(d.negative_share, 13)} "
            f"{_number(d.steps_per_success, 6)} {_number(d.obstacle_charges_per_success, 7)}")
    lines.append("(G: discounted return, R: undiscounted; '| success': over successful episodes; G<0: share of "
                 "successes that earn less than standing still in open space; steps and charges per success, "
                 "charges being the steps the obstacle term was charged on)")
    unplanned = max(d.unplanned for d in result.drivers)
    if unplanned:
        lines.append(f"no route exists on {unplanned} of {result.episodes} worlds: the oracles' failures there are "
                     "the world's, not the reward's")
    return "\n".join(lines)


def _percent(value: float, width: int) -> str:
    return f"{'-':>{width}}" if value != value else f"{value:>{width}.0%}"


@cli.command("export-weights")
@click.argument("source", type=click.Path(exists=True), metavar="CHECKPOINT")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), metavar="FILE.pt",
              help="Where to write the weights file.")
@click.option("--overwrite", is_flag=True, help="Replace FILE.pt if it exists.")
def export_weights_command(source: str, out: str, overwrite: bool) -> None:
    """Write a trained agent's weights alone (a checkpoint file, or a run folder's last checkpoint).

    The file keeps the network, the training config, seed and step: qrkit eval, record and view take
    it wherever they take a checkpoint. It leaves out the replay, optimizer and RNG states, so it is
    small enough to share or commit, and a run cannot resume from it.
    """
    from qrkit.agents.checkpoint import save_weights

    path, checkpoint = save_weights(source, out, overwrite=overwrite)
    click.echo(f"{path}: weights of {checkpoint}, {path.stat().st_size / 1e6:.2f} MB")


@cli.command("export")
@click.argument("dataset_path", type=click.Path(exists=True, file_okay=False), metavar="DATASET")
@click.option("--format", "fmt", type=click.Choice(["minari"]), default="minari", show_default=True,
              help="minari: a Minari dataset (Farama's offline-RL format), in MINARI_DATASETS_PATH "
                   "(default ~/.minari/datasets).")
@click.option("--out", "name", required=True, metavar="NAME",
              help="The Minari dataset id, e.g. qrkit/sample-small-v0.")
@click.option("--overwrite", is_flag=True, help="Replace a Minari dataset of that id.")
def export_command(dataset_path: str, fmt: str, name: str, overwrite: bool) -> None:
    """Export DATASET (a qrkit dataset folder) for other tools.

    Minari: every episode with the observations of qrkit/Nav-v0 (image stack, scan, goal), actions,
    rewards, terminations and truncations, and the env spec with the recorded task, so that
    `minari.load_dataset(NAME).recover_environment()` makes the same task. Needs `pip install
    'qrkit[minari]'`.
    """
    from qrkit.interop.minari import export_minari
    from qrkit.log.dataset import open_dataset

    dataset = open_dataset(dataset_path)
    exported = export_minari(dataset, name, overwrite=overwrite)
    click.echo(f"{name}: {exported.total_episodes} episodes, {exported.total_steps} steps (Minari, "
               f"{exported.spec.data_path})")


@cli.command("verify")
@click.argument("path", type=click.Path(exists=True))
def verify_command(path: str) -> None:
    """Re-simulate each episode of PATH (a dataset folder or one .mcap) and compare bit for bit.

    Replays the recorded actions from the recorded config and seed and checks every observation,
    reward and pose; prints 'identical' or the first divergence (topic, step, field). Exits 1 when
    any episode differs or cannot be read.
    """
    from qrkit.log.verify import verify_path

    with Progress("verify", None, "episodes") as progress:
        def advance(file: Path, problem: str | None) -> None:
            progress.advance()
            click.echo(f"{file}: identical" if problem is None else problem)

        results = verify_path(path, on_start=progress.grow, on_episode=advance)
    failures = sum(problem is not None for _, problem in results)
    if failures:
        click.echo(f"{failures} of {len(results)} episodes differ or could not be checked", err=True)
        raise SystemExit(1)
    click.echo(f"all {len(results)} episodes identical")


@cli.command("view")
@click.argument("paths", nargs=-1, required=True, metavar="PATH...")
@click.option("--save", type=click.Path(dir_okay=False), default=None, metavar="FILE.rrd",
              help="Write the recording to FILE.rrd (open it later with `rerun FILE.rrd`).")
@click.option("--spawn/--no-spawn", default=None,
              help="Open a Rerun viewer and stream to it. Default: when there is a display (DISPLAY or "
                   "WAYLAND_DISPLAY) and no --save. Without a viewer and without --save the recording is "
                   "written to qrkit-view.rrd in the current folder (replacing it).")
@click.option("--overwrite", is_flag=True, help="Replace an existing --save file (a regular file; never a link). "
              "It is replaced only once the new recording is complete.")
def view_command(paths: tuple[str, ...], save: str | None, spawn: bool | None, overwrite: bool) -> None:
    """Draw each PATH in Rerun: a dataset folder, an episode .mcap, an eval report .json (qrkit eval
    --out) or a training run folder; several PATHs go into one recording.

    Episodes: a top-down map (walls, cubes with the 1.5 m reach of the obstacle penalty, goal, start),
    the trajectory growing step by step, robot pose, lidar hits, camera frames, each reward term,
    return, goal distance, the return quantiles where they were logged, and the outcome. Runs that
    drove the same world are overlaid in distinct colours; an eval report draws every policy's path
    on each of its worlds. Training runs: return, success rate, loss, mean Q and epsilon against steps (on the
    train_step timeline).
    """
    from qrkit.view import choose_outputs, view

    outputs = choose_outputs(save, spawn, overwrite=overwrite)
    with Progress("view", None, "episodes") as progress:
        def start(episodes: int) -> None:
            progress.grow(episodes)

        def advance(description: str) -> None:
            progress.advance(description)

        summary = view(list(paths), outputs, on_start=start, on_episode=advance)
    drawn = f"{summary.episodes} episodes on {summary.worlds} worlds"
    if summary.training_runs:
        drawn += f", {summary.training_runs} training runs"
    if outputs.spawn:
        click.echo(f"{drawn}: sent to the Rerun viewer")
    if outputs.save is not None:
        click.echo(f"{outputs.save}: {drawn}; open it with: {_rerun_command()} {outputs.save}")


def _rerun_command() -> str:
    """`rerun` where it is on PATH, else the one installed beside this Python (a venv not activated)."""
    import shutil
    import sys

    beside = Path(sys.executable).parent / "rerun"
    return "rerun" if shutil.which("rerun") or not beside.exists() else str(beside)


def _task_not_chosen() -> bool:
    """Neither --preset nor --config was given."""
    context = click.get_current_context()
    return all(context.get_parameter_source(name) is click.core.ParameterSource.DEFAULT
               for name in ("preset_name", "config_path"))


_SUMMARY_COLUMNS = (  # (header, width, cell of a policy's aggregate)
    ("episodes", 8, lambda s, w: f"{s['episodes']:>{w}d}"),
    ("success", 8, lambda s, w: f"{s['success_rate']:>{w}.0%}"),
    ("collision", 9, lambda s, w: f"{s['collision_rate']:>{w}.0%}"),
    ("timeout", 8, lambda s, w: f"{s['timeout_rate']:>{w}.0%}"),
    ("loop", 5, lambda s, w: f"{s['loop_rate']:>{w}.0%}"),
    ("steps", 7, lambda s, w: f"{s['mean_steps']:>{w}.1f}"),
    ("route m", 8, lambda s, w: _number(s["mean_path_length"], w)),
    ("avoid m", 8, lambda s, w: _number(s["mean_avoidance_path"], w)),
    ("SPL", 5, lambda s, w: f"{s['spl']:>{w}.2f}"),
    ("return", 7, lambda s, w: f"{s['mean_return']:>{w}.1f}"),
)
_ROUNDS_COLUMNS = (
    ("rounds", 7, lambda s, w: f"{s['rounds']['rounds']:>{w}d}"),
    ("goals", 6, lambda s, w: f"{s['rounds']['goals']:>{w}d}"),
)


def _summary_table(report: dict) -> str:
    """One row per policy; route and avoidance path are over successful episodes."""
    names = [p["name"] for p in report["policies"]]
    budget = report["step_budget"] is not None
    columns = _SUMMARY_COLUMNS + (_ROUNDS_COLUMNS if budget else ())
    width = max(10, *(len(name) for name in names))
    header = f"{'policy':<{width}} " + " ".join(f"{title:>{w}}" for title, w, _ in columns)
    lines = [header, "-" * len(header)]
    for name in names:
        aggregate = report["aggregate"][name]
        lines.append(f"{name:<{width}} " + " ".join(cell(aggregate, w) for _, w, cell in columns))
    lines.append("(loop: timeouts that ended standing still or turning in place on one action; trained agents "
                 + (f"{report['epsilon']}-greedy)" if report["epsilon"] else "greedy)"))
    if budget:
        lines.append(f"(rounds and goals: within {report['step_budget']} steps driven back to back)")
    return "\n".join(lines)


def _number(value: float | None, width: int) -> str:
    return f"{'-':>{width}}" if value is None or value != value else f"{value:>{width}.2f}"


@cli.command("probe")
@click.argument("checkpoint", type=click.Path(exists=True), metavar="CHECKPOINT")
@click.option("--dataset", type=click.Path(exists=True, file_okay=False), default=None, metavar="DIR",
              help="Draw the states from this recorded dataset instead of the checkpoint's own replay (needed for "
                   "weights-only files).")
@click.option("--states", type=click.IntRange(min=2), default=512, show_default=True,
              help="States drawn uniformly from the replay or the dataset.")
@click.option("--seed", type=click.IntRange(min=0, max=MAX_SEED), default=0, show_default=True,
              help="Seeds the draw and the swaps.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def probe_command(checkpoint: str, dataset: str | None, states: int, seed: int, as_json: bool) -> None:
    """How a trained network sees its inputs: on states of its replay (or --dataset), its Q(s, a) against the
    largest return the reward allows, each extractor's feature norm, the head's dead hidden units, and per
    observation key how often the greedy action changes when that key is swapped between states.

    CHECKPOINT is a checkpoint file or a run folder (its last checkpoint). A healthy agent keeps Q below the
    bound, and its greedy action follows the goal as well as the sensors.
    """
    import json

    from qrkit.train.probe import probe_checkpoint

    report = probe_checkpoint(checkpoint, dataset=dataset, states=states, seed=seed)
    if as_json:
        click.echo(json.dumps(report.to_dict(), indent=2))
        return
    bound = ("no bound (the reward has a positive penalty)" if report.q_bound is None else
             f"{report.q_above_bound:.0%} of them above the largest return the reward allows from there "
             f"(at most {report.q_bound:.3g})")
    click.echo(f"{report.checkpoint} (step {report.step}), {report.states} states from {report.source}:")
    click.echo(f"  Q(s, a) mean {report.q_mean:.3g}; {bound}")
    click.echo("  feature norm per row: " + ", ".join(f"{k} {v:.3g}" for k, v in report.feature_norm.items())
               + f"; dead hidden units {report.dead_units:.0%}")
    click.echo("  greedy action changed by swapping between states: "
               + ", ".join(f"{k} {v:.0%}" for k, v in report.swap.items()))


@cli.command("doctor")
@click.option("--no-check", is_flag=True, help="Only print what this machine is; skip the reference run.")
@click.option("--json", "as_json", is_flag=True, help="Print everything as JSON.")
def doctor_command(no_check: bool, as_json: bool) -> None:
    """What to run when a number does not reproduce: versions, the CPU, the kernels and threads torch uses,
    and a short fixed training in the --reproducible mode against its recorded digest.

    Exit code 0 when the reference run gives the recorded bytes, 1 when it does not or cannot run here.
    Logs (recordings, datasets) are bit-identical on every machine; training numbers only in the
    reproducible mode, on x86-64 CPUs with AVX2, with the same torch and thread count.
    """
    import json
    from importlib import metadata

    import torch

    from qrkit.kernels import cpu, kernel_settings, unsupported
    from qrkit.train.reference import REFERENCE_DIGEST, check_reference

    def version(package: str) -> str:
        try:
            return metadata.version(package)
        except metadata.PackageNotFoundError:
            return "not installed"

    report: dict[str, Any] = {
        "versions": {name: version(name) for name in ("qrkit", "torch", "numpy", "pybullet", "mcap", "rerun-sdk")},
        "cpu": cpu(),
        "kernels": {**kernel_settings(), "mkl": torch.backends.mkl.is_available(),
                    "onednn": torch.backends.mkldnn.is_available()},
        "reproducible_mode": unsupported() or "supported",
    }
    check = None
    if not no_check:
        with Progress("doctor", None, "reference run") as progress:
            progress.update(0, "training the reference run in the reproducible mode")
            check = check_reference()
        report["reference"] = {"expected": REFERENCE_DIGEST, "computed": check.digest, "matches": check.matches,
                               "problem": check.problem, "seconds": round(check.seconds, 1)}
    if as_json:
        click.echo(json.dumps(report, indent=2))
    else:
        for title, values in (("versions", report["versions"]), ("kernels", report["kernels"])):
            click.echo(f"{title}: " + ", ".join(f"{key} {value}" for key, value in values.items()))
        machine = report["cpu"]
        click.echo(f"cpu: {machine['model']} ({machine['machine']}, {machine['cores']} cores), "
                   f"flags {' '.join(machine['flags']) or 'none of note'}")
        click.echo(f"reproducible mode: {report['reproducible_mode']}")
        if check is not None:
            verdict = ("matches the recorded digest: this machine trains the recorded numbers" if check.matches
                       else f"DIFFERS from the recorded {REFERENCE_DIGEST[:16]}…: {check.digest}" if check.digest
                       else f"not run: {check.problem}")
            click.echo(f"reference run ({check.seconds:.0f} s): {verdict}")
    if check is not None and not check.matches:
        raise SystemExit(1)


cli.add_command(sweep)
cli.add_command(dataset)
cli.add_command(import_command)


def main() -> None:
    restart_reproducible(sys.argv[1:])
    cli()

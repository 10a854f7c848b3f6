"""`qrkit train`, `export-weights`, `probe` and `doctor`: training runs, their weights, how they see, and
whether this machine reproduces them."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import click

from qrkit.agents.config import ALGORITHMS, OBJECTIVES, PRECISIONS
from qrkit.parallel import MAX_THREADS
from qrkit.seeding import MAX_SEED
from qrkit.train.config import DEFAULT_PRESET, DEVICES, PRESET_HELP, PRESET_NAMES

from .common import reproducible_option
from .progress import Progress
from .tables import eval_status, held_out_status, train_status

if TYPE_CHECKING:  # the library loads only when a command runs, so that --help stays fast
    pass


@click.command("train")
@click.option("--out", required=True, type=click.Path(file_okay=False), metavar="RUN_DIR",
              help="Run folder: config.json, metrics.jsonl, checkpoints/ and a `last` pointer.")
@click.option("--preset", "preset_name", type=click.Choice(PRESET_NAMES), default=None,
              help=" ".join(f"{name}: {PRESET_HELP[name]}." for name in PRESET_NAMES)
              + f" Default: {DEFAULT_PRESET}.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), metavar="FILE", default=None,
              help="YAML or JSON training config (sim, agent, steps, …), as `qrkit config --training` prints it; "
                   "keys left out keep the defaults: the paper's task and Table III, its agent read as "
                   "paper-literal reads it (start from `qrkit config --training --preset paper` for the one "
                   "that learns).")
@click.option("--algo", type=click.Choice(list(ALGORITHMS)), default=None,
              help="Override the algorithm (d3qn is the paper's comparison).")
@click.option("--per/--no-per", default=None, help="Override prioritized replay.")
@click.option("--objective", type=click.Choice(list(OBJECTIVES)), default=None,
              help="What an update minimises: td, the algorithm's TD loss (the default); cql, the TD loss plus "
                   "--cql-alpha times CQL(H)'s regulariser, which keeps actions the logs never took from being "
                   "valued above theirs; bc, cross-entropy on the logged actions (behaviour cloning, --offline "
                   "only). cql is meant for --offline (live, it also runs).")
@click.option("--cql-alpha", type=float, default=None, help="Override CQL's weight on its regulariser "
              "(agent.cql_alpha); only with the cql objective.")
@click.option("--eval-episodes", type=click.IntRange(min=0), default=None,
              help="Evaluate the agent greedily on this many held-out worlds every --eval-every steps (offline: "
                   "updates) and at the end: rows of kind 'eval' in metrics.jsonl, and the status line's held-out "
                   "success. 0: none (the configs' eval_episodes).")
@click.option("--eval-every", type=click.IntRange(min=1), default=None,
              help="Override the steps (offline: updates) between evaluations (eval_every).")
@click.option("--eval-seed", type=click.IntRange(min=0, max=MAX_SEED), default=None,
              help="Override the base seed of the evaluation's worlds (eval_seed; keep it apart from the seed of "
                   "final reports, 1000 in qrkit's).")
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
@click.option("--validation", "validation", multiple=True, type=click.Path(exists=True, file_okay=False),
              metavar="DIR", help="Held-out logs (e.g. `qrkit dataset split`'s val part; repeatable): every "
              "--eval-every steps, the TD error, the share of logged actions the agent takes greedily and its value "
              "of the episodes' first states on them, as rows of kind 'held_out' in metrics.jsonl.")
@click.option("--record", "record_dir", type=click.Path(file_okay=False), default=None, metavar="DIR",
              help="Also write every live training episode to DIR as a dataset (qrkit record's format).")
@click.option("--resume", is_flag=True, help="Continue the run in RUN_DIR from its last checkpoint, exactly; with a "
              "larger --steps, extend a finished run.")
@click.option("--overwrite", is_flag=True, help="Replace the run in RUN_DIR (only a run folder, and only its own "
              "files).")
@click.option("--device", type=click.Choice(DEVICES), default="auto", show_default=True,
              help="auto: CUDA when available.")
@click.option("--threads", type=click.IntRange(min=1, max=MAX_THREADS), default=1, show_default=True,
              help="torch CPU threads. One per process is fastest where runs share the cores (two runs on "
                   "two cores); more only pay on an otherwise idle machine.")
@reproducible_option
def train_command(out: str, preset_name: str | None, config_path: str | None, algo: str | None, per: bool | None,
                  objective: str | None, cql_alpha: float | None, eval_episodes: int | None, eval_every: int | None,
                  eval_seed: int | None, precision: str | None, steps: int | None, checkpoint_every: int | None,
                  seed: int, datasets: tuple[str, ...], offline: bool, validation: tuple[str, ...],
                  record_dir: str | None, resume: bool, overwrite: bool, device: str, threads: int,
                  reproducible: bool) -> None:
    """Train a QR-D3QN-family agent, live in the sim or from recorded logs.

    Live training is ε-greedy in the sim; --dataset prefills the replay from logs recorded with
    `qrkit record`, and --offline learns from them alone. A run killed at any point continues with
    --resume exactly as if it had never stopped (same seed, CPU).
    """
    import torch

    from qrkit.errors import QrkitError
    from qrkit.train.config import resolve_device, resolve_train_config
    from qrkit.train.loop import train

    if cql_alpha is not None and objective != "cql":
        raise QrkitError("--cql-alpha weighs CQL's regulariser: give it with --objective cql")
    config = resolve_train_config(preset_name, config_path, {
        "agent.algo": algo, "agent.per": per, "agent.objective": objective, "agent.cql_alpha": cql_alpha,
        "eval_episodes": eval_episodes, "eval_every": eval_every, "eval_seed": eval_seed,
        "agent.precision": precision, "steps": steps,
        "checkpoint_every": checkpoint_every, "reproducible": reproducible or None,
    })
    torch.set_num_threads(threads)
    device = resolve_device(device)
    last: dict = {}
    evaluated: dict = {}
    held: dict = {}
    with Progress("train", config.steps, "steps") as progress:
        def report(row: dict[str, Any]) -> None:
            if row["kind"] != "train":
                (evaluated if row["kind"] == "eval" else held).update(row)
                return
            last.update(row)
            status = train_status(row) + (f"; {eval_status(evaluated)}" if evaluated else "")
            progress.update(row["step"], status, rate=row["steps_per_s"])

        result = train(out, config, seed=seed, datasets=list(datasets), offline=offline, validation=list(validation),
                       resume=resume,
                       overwrite=overwrite, record_dir=record_dir, device=device, on_progress=report,
                       on_note=lambda note: click.echo(note, err=True))
    status = f"; {train_status(last)}, {last['steps_per_s']:.0f} steps/s" if last else ""
    status += f"; {eval_status(evaluated)}" if evaluated else ""
    status += f"; {held_out_status(held)}" if held else ""
    done = result.state
    click.echo(f"{out}: {done.step} steps, {done.updates} updates, {done.episodes} episodes{status}; "
               f"last checkpoint in {out}/last")


@click.command("export-weights")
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


@click.command("probe")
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
    observation key how often the greedy action changes when that key is swapped between states. With
    --dataset (logs it did not train on) and a full checkpoint, also its TD error there, the share of logged
    actions it takes greedily and its value of the episodes' first states.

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
    if report.held_out is not None:
        held, value = report.held_out, report.held_out["initial_value"]
        click.echo(f"  on them as held-out logs: TD error {held['td_error']:.3g}, logged action taken "
                   f"{held['action_agreement']:.0%}" + ("" if value is None else f", initial-state value {value:.3g}"))


@click.command("doctor")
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

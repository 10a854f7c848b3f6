"""`qrkit record`, `info`, `verify` and `export`: recorded episodes, their validation and other formats."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from qrkit.config import SimConfig
from qrkit.parallel import MAX_WORKERS
from qrkit.seeding import MAX_SEED

from .common import config_options, reproducible_option
from .progress import Progress
from .tables import dataset_summary, episode_summary, run_summary

if TYPE_CHECKING:  # the library loads only when a command runs, so that --help stays fast
    pass


@click.command("record")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), metavar="DIR",
              help="Dataset folder to write (meta/info.json, meta/episodes.jsonl, data/*.mcap).")
@click.option("--episodes", type=click.IntRange(min=1), default=10, show_default=True,
              help="Episodes the dataset should hold (with --resume: in total).")
@click.option("--seed", type=click.IntRange(min=0, max=MAX_SEED), default=0, show_default=True,
              help="Base seed: episode k uses a seed derived from (seed, k).")
@click.option("--policy", default="scripted", show_default=True, metavar="POLICY",
              help="Who drives: random, scripted, or a trained agent (a checkpoint file or run folder), greedy.")
@config_options
@click.option("--workers", type=click.IntRange(min=1, max=MAX_WORKERS), default=1, show_default=True,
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


@click.command("info")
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
        click.echo(json.dumps(summary.to_dict(), indent=2, allow_nan=False) if as_json else run_summary(summary))
        return
    report = inspect_path(path)
    if as_json:
        click.echo(json.dumps(report.to_dict(), indent=2))
    else:
        click.echo(dataset_summary(report) if isinstance(report, DatasetReport) else episode_summary(report))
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


@click.command("export")
@click.argument("dataset_path", type=click.Path(exists=True, file_okay=False), metavar="DATASET")
@click.option("--format", "fmt", type=click.Choice(["minari"]), default="minari", show_default=True,
              help="minari: a Minari dataset (Farama's offline-RL format), in MINARI_DATASETS_PATH "
                   "(default ~/.minari/datasets).")
@click.option("--out", "name", required=True, metavar="NAME",
              help="The Minari dataset id, e.g. qrkit/sample-small-v0.")
@click.option("--overwrite", is_flag=True, help="Replace a Minari dataset of that id.")
@click.option("--ref-min-score", type=float, default=None,
              help="The mean return that `minari.get_normalized_score` maps to 0 (D4RL's: a random policy's; "
                   "`qrkit eval random … --out R.json` gives it as mean_return). With --ref-max-score.")
@click.option("--ref-max-score", type=float, default=None,
              help="The mean return it maps to 1 (D4RL's: an expert's, 100 in its tables; qrkit's tables: the online "
                   "agent's).")
def export_command(dataset_path: str, fmt: str, name: str, overwrite: bool, ref_min_score: float | None,
                   ref_max_score: float | None) -> None:
    """Export DATASET (a qrkit dataset folder) for other tools.

    Minari: every episode with the observations of qrkit/Nav-v0 (image stack, scan, goal), actions,
    rewards, terminations and truncations, and the env spec with the recorded task, so that
    `minari.load_dataset(NAME).recover_environment()` makes the same task. Needs `pip install
    'qrkit[minari]'`.
    """
    from qrkit.errors import QrkitError
    from qrkit.interop.minari import export_minari
    from qrkit.log.dataset import open_dataset

    if (ref_min_score is None) != (ref_max_score is None):
        raise QrkitError("give --ref-min-score and --ref-max-score together (Minari normalises by both)")
    dataset = open_dataset(dataset_path)
    reference = None if ref_min_score is None or ref_max_score is None else (ref_min_score, ref_max_score)
    exported = export_minari(dataset, name, overwrite=overwrite, reference=reference)
    click.echo(f"{name}: {exported.total_episodes} episodes, {exported.total_steps} steps (Minari, "
               f"{exported.spec.data_path})")


@click.command("verify")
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

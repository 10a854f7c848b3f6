"""`qrkit`: simulate, record, train, evaluate and view QR-D3QN robot navigation."""

from __future__ import annotations

import click

import qrkit
from qrkit_cli.common import QrkitGroup, config_options
from qrkit.config import SimConfig, dump_config
from qrkit.eval import evaluate, summarize
from qrkit.policies import BUILTIN_POLICIES


@click.group(cls=QrkitGroup, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(qrkit.__version__, "--version", prog_name="qrkit")
def cli() -> None:
    """Reproducible distributional-RL robot navigation (QR-D3QN, "Path planning of improved DQN
    based on quantile regression").

    A car with a camera and a 180° lidar drives to a goal among cube obstacles in a headless
    PyBullet world; one seed means the same world and the same run everywhere.
    """


@cli.command("config")
@config_options
@click.option("--format", "fmt", type=click.Choice(["yaml", "json"]), default="yaml", show_default=True,
              help="Output format.")
def config_command(config: SimConfig, fmt: str) -> None:
    """Print the resolved task config (edit it and pass it back with --config FILE)."""
    click.echo(dump_config(config, fmt), nl=False)


@cli.command("eval")
@click.argument("policies", nargs=-1, required=True, metavar="POLICY...")
@config_options
@click.option("--episodes", type=click.IntRange(min=1), default=10, show_default=True,
              help="Episodes per policy.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Base seed: episode k's world comes from (seed, k), the same for every policy.")
def eval_command(policies: tuple[str, ...], config: SimConfig, episodes: int, seed: int) -> None:
    """Run each POLICY (random, scripted) on the same seeded worlds and compare outcomes.

    Prints success, collision and timeout rates, mean steps and mean path length per policy.
    """
    from tqdm import tqdm

    unknown = [name for name in policies if name not in BUILTIN_POLICIES]
    if unknown:
        raise click.BadParameter(
            f"unknown policy {unknown[0]!r} (choose from: {', '.join(BUILTIN_POLICIES)})", param_hint="POLICY"
        )
    rows = []
    for name in policies:
        with tqdm(total=episodes, desc=name, unit="ep", leave=False, disable=None) as bar:
            def advance(result, bar=bar):
                bar.set_postfix_str(f"last: {result.outcome} in {result.steps} steps")
                bar.update()

            results = evaluate(config, BUILTIN_POLICIES[name], episodes, seed, on_episode=advance)
        rows.append((name, summarize(results)))
    click.echo(_summary_table(rows))


def _summary_table(rows: list[tuple[str, dict]]) -> str:
    header = f"{'policy':<10} {'episodes':>8} {'success':>8} {'collision':>9} {'timeout':>8} {'steps':>7} {'path m':>7}"
    lines = [header, "-" * len(header)]
    for name, s in rows:
        lines.append(
            f"{name:<10} {s['episodes']:>8d} {s['success_rate']:>8.0%} {s['collision_rate']:>9.0%} "
            f"{s['timeout_rate']:>8.0%} {s['mean_steps']:>7.1f} {s['mean_path_length']:>7.2f}"
        )
    return "\n".join(lines)


def main() -> None:
    cli()

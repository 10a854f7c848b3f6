"""`qrkit`: simulate, record, train, evaluate and view QR-D3QN robot navigation."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

import click

import qrkit
from qrkit.config import dump_config
from qrkit.train.config import DEFAULT_PRESET, PRESET_NAMES

from .bags import import_command
from .common import QrkitGroup, restart_reproducible
from .dataset import dataset
from .evaluation import eval_command, reward_audit_command
from .logs import export_command, info_command, record_command, verify_command
from .sweep import sweep
from .training import doctor_command, export_weights_command, probe_command, train_command
from .viewing import view_command

if TYPE_CHECKING:  # the library loads only when a command runs, so that --help stays fast
    pass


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
                   "--training: the training preset, a task meaning Table III's agent on it as first read "
                   "(paper-literal's agent).")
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


for command in (eval_command, record_command, info_command, train_command, reward_audit_command, export_weights_command,
                export_command, verify_command, view_command, probe_command, doctor_command, sweep, dataset,
                import_command):
    cli.add_command(command)


def main() -> None:
    restart_reproducible(sys.argv[1:])
    cli()

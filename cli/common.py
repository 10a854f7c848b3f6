"""What every subcommand shares: config options, and turning user errors into one clear line."""

from __future__ import annotations

import functools

import click

from qrkit.config import SimConfig, load_config
from qrkit.errors import QrkitError
from qrkit.train.config import PRESET_NAMES, task_preset


class UserError(click.ClickException):
    """A `QrkitError` shown as 'Error: …' with exit code 2, never a traceback."""

    exit_code = 2


class QrkitGroup(click.Group):
    """Turns every `QrkitError` raised below it into a `UserError`."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except QrkitError as exc:
            raise UserError(str(exc)) from None


def config_options(command):
    """--preset / --config, resolved into one validated `config` argument."""

    @click.option("--preset", "preset_name", type=click.Choice(PRESET_NAMES), default=None,
                  help="The task (default: paper). A training preset means the task it trains on: fast is "
                       "small, paper-lidar is paper.")
    @click.option("--config", "config_path", metavar="FILE", default=None, type=click.Path(dir_okay=False),
                  help="YAML or JSON config file; keys left out keep the defaults.")
    @functools.wraps(command)
    def wrapper(*args, preset_name, config_path, **kwargs):
        return command(*args, config=resolve_config(preset_name, config_path), **kwargs)

    return wrapper


def resolve_config(preset_name: str | None, config_path: str | None) -> SimConfig:
    if preset_name is not None and config_path is not None:
        raise QrkitError("give either --preset or --config, not both")
    if config_path is not None:
        return load_config(config_path)
    return task_preset(preset_name or "paper")

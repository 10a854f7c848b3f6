"""What every subcommand shares: config options, and turning user errors into one clear line."""

from __future__ import annotations

import errno
import functools

import click

from qrkit.config import SimConfig, load_config
from qrkit.errors import QrkitError
from qrkit.train.config import PRESET_NAMES, task_preset


class UserError(click.ClickException):
    """A `QrkitError` shown as 'Error: …' with exit code 2, never a traceback."""

    exit_code = 2


class QrkitGroup(click.Group):
    """Turns every `QrkitError` raised below it into a `UserError`, and so every `OSError` too: a full
    disk, a read-only folder or a vanished file is the machine's state, not a bug, and deserves one
    line naming the file rather than a traceback (the work done so far is kept: files are replaced
    atomically and `--resume` continues)."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except QrkitError as exc:
            raise UserError(str(exc)) from None
        except OSError as exc:
            raise UserError(os_error_line(exc)) from None


def os_error_line(exc: OSError) -> str:
    where = f"{exc.filename}: " if exc.filename else ""
    line = f"{where}{exc.strerror or exc}"
    if exc.errno == errno.ENOSPC:
        line += " (free some space, then rerun with --resume where the command has it)"
    return line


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

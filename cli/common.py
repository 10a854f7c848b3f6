"""What every subcommand shares: config options, and turning user errors into one clear line.

Exit codes: 0 done; 2 a user error (a `QrkitError` from the library, an `OSError` of the machine, or
click's own complaint about the command line), always shown as 'Error: …'; 1 a check that ran and
found problems (`qrkit info` on an invalid file, `qrkit verify` on an episode that differs).
"""

from __future__ import annotations

import errno
import functools
from collections.abc import Callable
from typing import Any

import click

from qrkit.errors import QrkitError
from qrkit.train.config import DEFAULT_PRESET, PRESET_NAMES, resolve_task


class UserError(click.ClickException):
    """A `QrkitError` shown as 'Error: …' with exit code 2, never a traceback."""

    exit_code = 2


class QrkitGroup(click.Group):
    """Turns every `QrkitError` raised below it into a `UserError`, and so every `OSError` too: a full
    disk, a read-only folder or a vanished file is the machine's state, not a bug, and deserves one
    line naming the file rather than a traceback (the work done so far is kept: files are replaced
    atomically and `--resume` continues). Click's own complaints about the command line become one
    line too, naming the --help to read, instead of the usage, a hint and the error on three."""

    def make_context(self, *args: Any, **kwargs: Any) -> click.Context:
        try:
            return super().make_context(*args, **kwargs)
        except click.UsageError as exc:
            raise one_line(exc) from None

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.UsageError as exc:
            raise one_line(exc) from None
        except QrkitError as exc:
            raise UserError(str(exc)) from None
        except OSError as exc:
            raise UserError(os_error_line(exc)) from None


def one_line(exc: click.UsageError) -> click.ClickException:
    """`exc` as "Error: …; see 'qrkit train --help'"; a command given no arguments where it needs
    some still shows its help (click's NoArgsIsHelpError)."""
    if isinstance(exc, click.exceptions.NoArgsIsHelpError) or exc.ctx is None:
        return exc
    return UserError(f"{exc.format_message().rstrip('.')}; see '{exc.ctx.command_path} --help'")


def os_error_line(exc: OSError) -> str:
    where = f"{exc.filename}: " if exc.filename else ""
    line = f"{where}{exc.strerror or exc}"
    if exc.errno == errno.ENOSPC:
        line += " (free some space, then rerun with --resume where the command has it)"
    return line


def config_options(command: Callable[..., Any], default: str = DEFAULT_PRESET) -> Callable[..., Any]:
    """--preset / --config, resolved into one validated `config` argument; `default` says, for --help, which
    task neither gives."""

    @click.option("--preset", "preset_name", type=click.Choice(PRESET_NAMES), default=None,
                  help=f"The task (default: {default}). A training preset means the task it trains on: "
                       "fast is small, paper-lidar is paper, paper-literal is paper with the camera's far "
                       "plane at 15 m.")
    @click.option("--config", "config_path", metavar="FILE", default=None, type=click.Path(dir_okay=False),
                  help="YAML or JSON config file; keys left out keep the defaults.")
    @functools.wraps(command)
    def wrapper(*args: Any, preset_name: str | None, config_path: str | None, **kwargs: Any) -> Any:
        return command(*args, config=resolve_task(preset_name, config_path), **kwargs)

    return wrapper


REPRODUCIBLE_FLAG = "--reproducible"


def reproducible_option(command: Callable[..., Any]) -> Callable[..., Any]:
    """--reproducible: run with torch's kernels capped (`qrkit.kernels`); refused where the mode is not in force.

    `main` restarts qrkit with the caps' variables set when the flag is given, since torch reads them as it
    loads; a command invoked otherwise (from Python, click's test runner) must have them set already.
    """

    @click.option(REPRODUCIBLE_FLAG, "reproducible", is_flag=True,
                  help="Cap torch's kernels at AVX2 (MKL, oneDNN, ATen), so that the same seed gives the same "
                       "numbers on any x86-64 CPU with AVX2 (other numbers than the default kernels'; "
                       "`qrkit doctor` checks this machine). qrkit restarts itself with the variables set.")
    @functools.wraps(command)
    def wrapper(*args: Any, reproducible: bool, **kwargs: Any) -> Any:
        if reproducible:
            from qrkit.kernels import check_reproducible

            check_reproducible()
        return command(*args, reproducible=reproducible, **kwargs)

    return wrapper


def restart_reproducible(argv: list[str]) -> None:
    """Replace this process by qrkit with the reproducible mode's variables set, when `argv` asks for the
    mode and they are not: they only take effect if set before torch loads. Returns where nothing is to do."""
    import os
    import sys

    from qrkit.kernels import REPRODUCIBLE_ENV, reproducible_environ

    if REPRODUCIBLE_FLAG not in argv or "--" in argv[:argv.index(REPRODUCIBLE_FLAG)]:
        return
    if all(os.environ.get(name) == value for name, value in REPRODUCIBLE_ENV.items()):
        return  # set already (or by the restart): the command checks the rest
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, "-m", "qrkit_cli", *argv], reproducible_environ(os.environ))

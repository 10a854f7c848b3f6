"""`qrkit view`: datasets, eval reports and training runs in one Rerun recording."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from .progress import Progress

if TYPE_CHECKING:  # the library loads only when a command runs, so that --help stays fast
    pass


@click.command("view")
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

    beside = Path(sys.executable).parent / "rerun"
    return "rerun" if shutil.which("rerun") or not beside.exists() else str(beside)

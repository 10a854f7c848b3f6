"""`qrkit dataset merge|filter|split`: new datasets from recorded ones, the sources untouched."""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

import click

from qrkit.seeding import MAX_SEED

from .progress import Progress

if TYPE_CHECKING:  # the library loads only when a command runs, so that --help stays fast
    from qrkit.log.dataset import Dataset

OUT_HELP = "The new dataset folder; written complete or not at all (a temporary DIR.partial until then)."
OVERWRITE_HELP = "Replace an existing output folder, if it holds only what qrkit dataset wrote there."


@click.group("dataset")
def dataset() -> None:
    """New datasets from recorded ones: merge several, keep the episodes that match, split one in two.

    Episode files are copied byte for byte (each checked against its row first) and numbered from 0; every
    row says which source and source episode it came from (info.json's sources). The outputs are datasets
    like any other: qrkit info, verify, train --dataset and export take them.

    \b
    qrkit dataset merge runs/rec-a runs/rec-b --out runs/all
    qrkit dataset filter runs/all --outcome success --out runs/successes
    qrkit dataset split runs/successes --fraction 0.9 --seed 0 --out runs/split
    """


def _progress(what: str, total: int) -> Progress:
    return Progress(what, total, "episodes")


def _done(dataset: Dataset) -> None:
    totals = dataset.info["totals"]
    click.echo(f"{dataset.root}: {totals['episodes']} episodes, {totals['steps']} steps, "
               f"success {totals['success_rate']:.0%}")


@dataset.command("merge")
@click.argument("sources", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False),
                metavar="DATASET...")
@click.option("--out", required=True, type=click.Path(), metavar="DIR", help=OUT_HELP)
@click.option("--overwrite", is_flag=True, help=OVERWRITE_HELP)
def merge_command(sources: tuple[str, ...], out: str, overwrite: bool) -> None:
    """One dataset with every episode of each DATASET, in the order given.

    They must share the task, the action table, the sensors, the topics and the episode format; the recording
    policies and seeds may differ (each source's is kept). Imported bags merge only with imported bags.
    """
    from qrkit.log.dataset import open_dataset
    from qrkit.log.edit import merge

    opened = [open_dataset(source) for source in sources]
    with _progress("merge", sum(len(d.rows) for d in opened)) as progress:
        _done(merge(opened, out, overwrite=overwrite, on_episode=lambda row: progress.advance()))


def _episodes(context: click.Context, parameter: click.Parameter, text: str | None) -> range | None:
    if text is None:
        return None
    match = re.fullmatch(r"([0-9]{1,19})(?:-([0-9]{1,19}))?", text)
    if match is None:
        raise click.BadParameter(f"{text[:40]!r}: give A-B (e.g. 0-99) or one episode number")
    start, end = int(match.group(1)), int(match.group(2) or match.group(1))
    if start > end:
        raise click.BadParameter(f"{text!r}: A-B with A <= B")
    return range(start, end + 1)


def _finite(context: click.Context, parameter: click.Parameter, value: float | None) -> float | None:
    if value is not None and not math.isfinite(value):
        raise click.BadParameter(f"{value}: not a finite number")
    return value


@dataset.command("filter")
@click.argument("source", type=click.Path(exists=True, file_okay=False), metavar="DATASET")
@click.option("--out", required=True, type=click.Path(), metavar="DIR", help=OUT_HELP)
@click.option("--outcome", type=click.Choice(["success", "collision", "timeout"]), default=None,
              help="Keep the episodes that ended so.")
@click.option("--seed", type=click.IntRange(min=0, max=MAX_SEED), default=None,
              help="Keep the episodes drawn with this episode seed.")
@click.option("--min-return", type=float, default=None, callback=_finite,
              help="Keep the episodes that returned at least this.")
@click.option("--episodes", "numbers", default=None, metavar="A-B", callback=_episodes,
              help="Keep the episodes numbered A to B (inclusive) in DATASET, e.g. 0-99.")
@click.option("--overwrite", is_flag=True, help=OVERWRITE_HELP)
def filter_command(source: str, out: str, outcome: str | None, seed: int | None, min_return: float | None,
                   numbers: range | None, overwrite: bool) -> None:
    """The episodes of DATASET that match every option given."""
    from qrkit.log.dataset import open_dataset
    from qrkit.log.edit import save

    kept = open_dataset(source).where(outcome=outcome, seed=seed, min_return=min_return, episodes=numbers)
    with _progress("filter", len(kept.rows)) as progress:
        _done(save(kept, out, overwrite=overwrite, on_episode=lambda row: progress.advance()))


@dataset.command("split")
@click.argument("source", type=click.Path(exists=True, file_okay=False), metavar="DATASET")
@click.option("--out", required=True, type=click.Path(), metavar="DIR",
              help="The folder for the two datasets, DIR/train and DIR/val; written together or not at all.")
@click.option("--fraction", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=0.9,
              show_default=True, help="The share of episodes that goes to DIR/train.")
@click.option("--seed", type=click.IntRange(min=0, max=MAX_SEED), default=0, show_default=True,
              help="Seeds the draw: the same seed gives the same split on any machine.")
@click.option("--overwrite", is_flag=True, help=OVERWRITE_HELP)
def split_command(source: str, out: str, fraction: float, seed: int, overwrite: bool) -> None:
    """DATASET's episodes in two datasets, drawn by episode: DIR/train (--fraction of them) and DIR/val."""
    from qrkit.log.dataset import open_dataset
    from qrkit.log.edit import save_split

    opened = open_dataset(source)
    with _progress("split", len(opened.rows)) as progress:
        parts = save_split(opened, out, fraction, seed, overwrite=overwrite,
                                on_episode=lambda row: progress.advance())
    for part in parts:
        _done(part)

"""What a PATH given to `qrkit view` is: episodes (a dataset folder or one .mcap), an eval report or a
training run. Each is opened far enough to know it is one, before anything is drawn."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qrkit.config import SimConfig
from qrkit.errors import QrkitError
from qrkit.log.dataset import INFO, Dataset, open_dataset
from qrkit.log.reader import EpisodeLog, read_episode
from qrkit.train.run import is_run_dir, read_metrics
from qrkit.view.report import ReportEpisode, report_episodes


class ViewError(QrkitError):
    """A PATH cannot be viewed; the message names it."""


@dataclass
class Episodes:
    """Logged episodes: a dataset's files in episode order, or one file."""

    path: Path
    files: list[Path]
    dataset: Dataset | None = None
    label: str = ""

    def read(self, index: int, topics: Iterable[str]) -> EpisodeLog:
        """Episode `index` of `files`; a dataset's is checked against its row."""
        if self.dataset is None:
            return read_episode(self.files[index], topics=topics)
        return self.dataset.read(self.dataset.rows[index], topics)


@dataclass
class Report:
    path: Path
    config: SimConfig
    episodes: list[ReportEpisode]
    label: str = ""

    @property
    def policies(self) -> list[str]:
        return list(dict.fromkeys(e.policy for e in self.episodes))


@dataclass
class TrainingRun:
    path: Path
    rows: list[dict[str, Any]]
    label: str = ""


Source = Episodes | Report | TrainingRun


def open_source(path: str | Path) -> Source:
    path = Path(path)
    if not path.exists():
        raise ViewError(f"{path}: no such file or folder")
    if path.is_dir():
        if (path / INFO).is_file():
            dataset = open_dataset(path)  # refuses a damaged or foreign index with its own message
            if not dataset.rows:
                raise ViewError(f"{path}: dataset has no episodes")
            return Episodes(path, [path / row["file"] for row in dataset.rows], dataset)
        if is_run_dir(path):
            return TrainingRun(path, read_metrics(path))
        raise ViewError(f"{path}: not a qrkit dataset folder ({INFO}) or training run folder "
                        "(config.json and metrics.jsonl)")
    if path.suffix == ".mcap":
        return Episodes(path, [path])
    if path.suffix == ".json":
        config, episodes = report_episodes(path)
        return Report(path, config, episodes)
    raise ViewError(f"{path}: not a dataset folder, episode .mcap, eval report .json or training run folder")


def open_sources(paths: list[str | Path]) -> list[Source]:
    """Every PATH opened and labelled: by its name, or by parent/name where names repeat."""
    if not paths:
        raise ViewError("nothing to view: give at least one PATH")
    first: dict[Path, str | Path] = {}
    for p in paths:  # a PATH given twice is one input
        first.setdefault(Path(p).resolve(), p)
    sources = [open_source(p) for p in first.values()]
    names = [_name(s.path) for s in sources]
    for source, name in zip(sources, names):
        source.label = name if names.count(name) == 1 else f"{source.path.resolve().parent.name}/{name}"
    labels = [s.label for s in sources]
    for i, source in enumerate(sources):
        if labels.count(source.label) > 1:  # the same path twice, or the same parent/name
            source.label += f" #{labels[:i + 1].count(source.label)}"
    return sources


def _name(path: Path) -> str:
    return path.stem if path.is_file() else path.resolve().name

"""The dataset folder people share: meta/info.json, meta/episodes.jsonl and one MCAP per episode.

Crash safety: an episode is written under a temporary name, fsynced and renamed when complete, and
only then is its row appended to episodes.jsonl (and fsynced), as soon as it is complete: with
several workers rows can come out of order, and a finished recording sorts them. A killed recording
loses at most the episodes in flight; the rows present always describe complete files.

Every file here may come from a stranger, so `open_dataset` is the one way in for the commands that
read a dataset: rows are checked and confined to data/, files are opened only if regular and within
the folder, with sizes bounded before reading (`qrkit.files.read_regular`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qrkit.config import SimConfig, stored_sim_config
from qrkit.errors import QrkitError, check_format
from qrkit.files import LOCK_FILE, TEMP_SUFFIX, read_regular
from qrkit.log.reader import MAX_EPISODE_BYTES, TRANSITION_TOPICS, EpisodeLog, LogError, Transitions, parse_episode
from qrkit.numbers import is_count, loads
from qrkit.sim import OUTCOMES

if TYPE_CHECKING:  # torch loads only for Dataset.torch()
    from qrkit.log.torch_view import TransitionDataset

DATASET_FORMAT = "qrkit-dataset"
DATASET_FORMAT_VERSION = 1
INFO = Path("meta/info.json")
EPISODES = Path("meta/episodes.jsonl")
DATA = Path("data")
MAX_INFO_BYTES = 1 << 24  # 16 MiB: a config, an action table and totals
MAX_INDEX_BYTES = 1 << 28  # 256 MiB: about a million rows
MAX_EPISODES = 1_000_000
"""The most episodes a dataset may hold: its index (about 250 bytes a row) stays within MAX_INDEX_BYTES."""
ROW_FIELDS: dict[str, tuple[type, ...]] = {
    "episode": (int,), "file": (str,), "seed": (int,), "steps": (int,), "return": (int, float),
    "outcome": (str,), "path_length": (int, float), "start_goal_distance": (int, float), "bytes": (int,),
    "sha256": (str,),
}
_EPISODE_NAME = re.compile(r"episode_(\d{6,})\.mcap")


class DatasetError(QrkitError):
    """A dataset folder is missing, damaged or does not match what was asked."""


def episode_file(index: int) -> Path:
    return DATA / f"episode_{index:06d}.mcap"


def episode_number(name: str) -> int | None:
    """k for the name `episode_file(k)` gives (without its folder), None for any other name."""
    match = _EPISODE_NAME.fullmatch(name)
    return int(match.group(1)) if match and match.group(0) == episode_file(int(match.group(1))).name else None


def read_info(root: Path) -> dict[str, Any]:
    if not os.path.lexists(root / INFO):
        raise DatasetError(f"{root}: not a qrkit dataset (no {INFO})")
    data = read_regular(root / INFO, limit=MAX_INFO_BYTES, inside=root, error=DatasetError)
    try:
        info = loads(data)
    except (ValueError, RecursionError) as exc:
        raise DatasetError(f"{root / INFO}: not a readable info file ({exc})") from None
    check_format(info, root / INFO, "dataset info file", DATASET_FORMAT, DATASET_FORMAT_VERSION, DatasetError)
    if not isinstance(info.get("config"), dict):
        raise DatasetError(f"{root / INFO}: no 'config' object")
    return info


def read_rows(root: Path) -> list[Any]:
    """The episode rows as parsed, unchecked (see `row_problems`); a torn last line (a crash mid-append)
    is ignored."""
    if not os.path.lexists(root / EPISODES):
        return []
    data = read_regular(root / EPISODES, limit=MAX_INDEX_BYTES, inside=root, error=DatasetError)
    rows = []
    lines = data.split(b"\n")
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rows.append(loads(line))
        except (json.JSONDecodeError, UnicodeDecodeError):
            if number == len(lines):  # no trailing newline: the append was cut short
                break
            raise DatasetError(f"{root / EPISODES}: line {number} is not JSON") from None
        except (ValueError, RecursionError) as exc:  # a number out of range, a key twice, nesting
            raise DatasetError(f"{root / EPISODES}: line {number} is not a row ({exc})") from None
    return rows


def held_episode(row: dict[str, Any]) -> int:
    """The episode number the row's file holds: its own, or, in a dataset made from others (`qrkit.log.edit`),
    the number it had in its source (`source_episode`)."""
    return row.get("source_episode", row["episode"])


def totals(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """info.json's totals over the rows: episodes, steps, outcomes, success rate, bytes."""
    outcomes = {name: sum(row["outcome"] == name for row in rows) for name in OUTCOMES}
    return {"episodes": len(rows), "steps": sum(row["steps"] for row in rows), "outcomes": outcomes,
            "success_rate": outcomes["success"] / len(rows) if rows else None,
            "bytes": sum(row["bytes"] for row in rows)}


def row_problems(row: Any) -> list[str]:
    """What is wrong with one index row: a missing field, a wrong type, a file that is not its
    episode's in data/ (so no row can name a file elsewhere); [] for a good row."""
    if not isinstance(row, dict):
        return ["not a JSON object"]
    problems = []
    for key, types in ROW_FIELDS.items():
        if key not in row:
            problems.append(f"no {key!r}")
        elif not isinstance(row[key], types) or isinstance(row[key], bool):
            problems.append(f"{key!r} is {row[key]!r}")
    for key in ("source", "source_episode"):  # a derived dataset's rows say where each episode came from
        if key in row and not is_count(row[key]):
            problems.append(f"{key!r} is {row[key]!r}, not a count")
    if problems:
        return problems
    if row["episode"] < 0 or row["seed"] < 0 or row["steps"] < 0 or row["bytes"] < 0:
        problems.append("a negative episode, seed, steps or bytes")
    elif row["file"] != str(episode_file(row["episode"])):
        problems.append(f"file {row['file']!r}, expected {str(episode_file(row['episode']))!r} "
                        f"(episode {row['episode']}'s file in {DATA}/)")
    if row["outcome"] not in OUTCOMES:
        problems.append(f"outcome {row['outcome']!r} is not one of {', '.join(OUTCOMES)}")
    return problems


@dataclass(init=False)
class Dataset:
    """A dataset folder whose info.json and rows check out: `qrkit.Dataset(path)` opens one (as LeRobotDataset
    and h5py.File open theirs; `Dataset.open(path)` is the same).

    Episodes are read lazily, each checked against its row when it is read: by index
    (`dataset[k]`), all in order (`episodes`), as transitions with frame stacks (`transitions`), or as
    a `torch.utils.data.Dataset` of transitions for one's own training code (`torch`). `where` keeps
    the episodes of an outcome or a seed. docs/api.md has a worked example.
    """

    root: Path
    info: dict[str, Any]
    rows: list[dict[str, Any]]
    """Sorted by episode number."""

    def __init__(self, root: str | Path, info: dict[str, Any] | None = None,
                 rows: list[dict[str, Any]] | None = None):
        """`Dataset(path)` opens and checks the folder; `info` and `rows` given (both) take a part of one
        already open as they are (what `where` returns)."""
        if info is None or rows is None:
            if info is not None or rows is not None:
                raise TypeError("give a dataset folder alone, or its info and rows both")
            opened = open_dataset(root)
            root, info, rows = opened.root, opened.info, opened.rows
        self.root, self.info, self.rows = Path(root), info, rows

    @classmethod
    def open(cls, root: str | Path) -> Dataset:
        return open_dataset(root)

    @property
    def config(self) -> SimConfig:
        """The task the episodes were recorded in (info.json's config, checked when the dataset opened)."""
        return stored_sim_config(self.info["config"])

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: int) -> EpisodeLog:
        return self.read(self.rows[index])

    def where(self, *, outcome: str | None = None, seed: int | None = None, min_return: float | None = None,
              episodes: range | None = None) -> Dataset:
        """The episodes that ended in `outcome`, were drawn with episode `seed`, returned at least `min_return`
        and are numbered within `episodes` (each left out: any); `.save(path)` writes them as a dataset."""
        if outcome is not None and outcome not in OUTCOMES:
            raise DatasetError(f"outcome {outcome!r} is not one of {', '.join(OUTCOMES)}")
        rows = [row for row in self.rows
                if (outcome is None or row["outcome"] == outcome) and (seed is None or row["seed"] == seed)
                and (min_return is None or row["return"] >= min_return)
                and (episodes is None or row["episode"] in episodes)]
        return Dataset(self.root, self.info, rows)

    def episodes(self, topics: Iterable[str] | None = None) -> Iterator[EpisodeLog]:
        """Each episode in order, read (with only `topics`, when given) as it is reached."""
        for row in self.rows:
            yield self.read(row, topics)

    def transitions(self, frame_stack: int | None = None) -> Iterator[Transitions]:
        """Each episode's (s, a, r, s', terminated, truncated), stacks of `frame_stack` frames (the
        recorded config's by default) rebuilt exactly as the env builds them."""
        stack = self.config.camera.frame_stack if frame_stack is None else frame_stack
        for log in self.episodes(TRANSITION_TOPICS):
            yield log.transitions(stack)

    def torch(self, frame_stack: int | None = None, cached_episodes: int = 8) -> TransitionDataset:
        """Every transition as a map-style `torch.utils.data.Dataset` of dicts of tensors (see
        `qrkit.log.torch_view.TransitionDataset`); episodes are read as indexes reach them."""
        from qrkit.log.torch_view import TransitionDataset

        return TransitionDataset(self, frame_stack, cached_episodes)

    def read(self, row: dict[str, Any], topics: Iterable[str] | None = None) -> EpisodeLog:
        """The row's episode, which must be the very file the row describes (size, sha256, episode, seed)."""
        return self.parse(row, self.episode_bytes(row), topics)

    def episode_bytes(self, row: dict[str, Any]) -> bytes:
        """The bytes of the row's file, which must be the very file the row describes (size, sha256)."""
        path = self.root / row["file"]
        data = read_regular(path, limit=MAX_EPISODE_BYTES, inside=self.root, error=LogError)
        if len(data) != row["bytes"] or hashlib.sha256(data).hexdigest() != row["sha256"]:
            raise LogError(f"{path}: not the file {EPISODES} lists (its size or sha256 differs); "
                           f"`qrkit info {self.root}` says more")
        return data

    def parse(self, row: dict[str, Any], data: bytes, topics: Iterable[str] | None = None) -> EpisodeLog:
        """`data`, the row's file (`episode_bytes`), as its episode, which must be the row's (episode, seed)."""
        path = self.root / row["file"]
        log = parse_episode(path, data, topics)
        if (log.episode, log.episode_seed) != (held_episode(row), row["seed"]):
            raise LogError(f"{path}: holds episode {log.episode} seed {log.episode_seed}, {EPISODES} says "
                           f"episode {held_episode(row)} seed {row['seed']}")
        return log

    def save(self, path: str | Path, *, overwrite: bool = False) -> Dataset:
        """These episodes (all of the folder, or the part `where` or `split` kept) as a dataset at `path`, their
        files copied byte for byte and numbered from 0 (`qrkit.log.edit`); the new dataset, opened."""
        from qrkit.log.edit import save

        return save(self, path, overwrite=overwrite)

    def split(self, fraction: float, *, seed: int) -> tuple[Dataset, Dataset]:
        """Two parts, the first with round(fraction × N) episodes, drawn by episode with `seed` (the same split
        for the same seed anywhere); `.save` each."""
        from qrkit.log.edit import split

        return split(self, fraction, seed)

    @staticmethod
    def merge(datasets: Iterable[str | Path | Dataset], path: str | Path, *, overwrite: bool = False) -> Dataset:
        """One dataset at `path` with every episode of `datasets` (folders or opened datasets), in order; they
        must share the task, action table, sensors, topics and episode format."""
        from qrkit.log.edit import merge

        return merge([d if isinstance(d, Dataset) else open_dataset(d) for d in datasets], path, overwrite=overwrite)


def open_dataset(root: str | Path) -> Dataset:
    """The dataset at `root`, its index checked; one `DatasetError` line for the first problem.

    What `qrkit verify`, `train --dataset` and `view` read through: rows are well-formed, name their
    own episode's file in data/, and no episode is listed twice.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: {'not a folder' if root.exists() else 'no such folder'}")
    info = read_info(root)
    rows = read_rows(root)
    seen: set[int] = set()
    for number, row in enumerate(rows, start=1):
        problems = row_problems(row)
        if not problems and row["episode"] in seen:
            problems = [f"episode {row['episode']} is listed twice"]
        if problems:
            raise DatasetError(f"{root / EPISODES}: row {number}: {problems[0]}; `qrkit info {root}` lists "
                               "every problem")
        seen.add(row["episode"])
    try:
        stored_sim_config(info["config"])
    except QrkitError as exc:
        raise DatasetError(f"{root / INFO}: its config is not a qrkit task ({exc})") from None
    return Dataset(root, info, sorted(rows, key=lambda row: row["episode"]))


def append_row(root: Path, row: dict[str, Any]) -> None:
    with (root / EPISODES).open("a") as stream:
        stream.write(json.dumps(row, sort_keys=True) + "\n")
        stream.flush()
        os.fsync(stream.fileno())


def make_folder(root: Path) -> None:
    """Create the dataset folder `root` (and its parents) unless it exists; one line if it cannot be."""
    if os.path.lexists(root) and not root.is_dir():
        raise DatasetError(f"{root}: exists and is not a folder")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"{root}: cannot create the folder ({exc.strerror or exc})") from None


def prepare(root: Path, *, resume: bool, overwrite: bool) -> None:
    """Make the folder `root` ready for recording; refuses to touch a non-empty folder without consent.

    `overwrite` removes only what a recording writes (meta/info.json, meta/episodes.jsonl, the files
    its rows list and qrkit's temporaries); anything else in the folder stays.
    """
    if resume and overwrite:
        raise DatasetError("give either --resume or --overwrite, not both")
    for part in (DATA, INFO.parent):
        if os.path.lexists(root / part) and ((root / part).is_symlink() or not (root / part).is_dir()):
            raise DatasetError(f"{root / part}: is a symlink or not a folder; qrkit records only into a folder "
                               "of its own")
    non_empty = any(entry.name != LOCK_FILE for entry in root.iterdir())
    if non_empty and overwrite:
        if not (root / INFO).exists():
            raise DatasetError(f"{root}: not a qrkit dataset; refusing to delete it for --overwrite")
        _remove_recording(root)
    elif non_empty and not resume:
        raise DatasetError(
            f"{root}: exists and is not empty; pass --resume to continue it or --overwrite to replace it"
        )
    elif non_empty and not (root / INFO).exists() and not _only_partials(root):
        raise DatasetError(f"{root}: not a qrkit dataset (no {INFO}); refusing to resume into it")
    try:
        (root / DATA).mkdir(exist_ok=True)
        (root / INFO.parent).mkdir(exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"{root}: cannot create its folders ({exc.strerror or exc})") from None


def _remove_recording(root: Path) -> None:
    """What a recording wrote: its index, the files the index lists, and its temporaries."""
    try:
        rows = read_rows(root)
    except DatasetError:
        rows = []
    listed = {row["file"] for row in rows if not row_problems(row)}
    for path in (root / DATA).iterdir() if (root / DATA).is_dir() else ():
        ours = str(path.relative_to(root)) in listed or (
            path.name.endswith(TEMP_SUFFIX) and episode_number(path.name.removesuffix(TEMP_SUFFIX)) is not None)
        if ours and not path.is_symlink() and path.is_file():
            path.unlink()
    for part in (EPISODES, INFO):
        (root / part).unlink(missing_ok=True)


def _only_partials(root: Path) -> bool:
    """What a recording killed before writing its first info.json leaves: empty folders, temporaries, the lock."""
    for path in root.rglob("*"):
        relative = path.relative_to(root)
        if relative == Path(LOCK_FILE):
            continue
        if path.is_dir():
            if relative not in (DATA, INFO.parent):
                return False
        elif relative.parent not in (DATA, INFO.parent) or not path.name.endswith(TEMP_SUFFIX):
            return False
    return True

"""New datasets from recorded ones: merge several, keep the episodes that match, split into two.

Episode files are copied byte for byte (checked against their rows first), so an episode keeps its seed,
outcome, provenance and sha256. Episodes are numbered anew, 0..N-1, so that the output is a dataset like
any other (no gaps that `qrkit info` would call lost); each row says where its episode came from
(`source`, an index into info.json's `sources`, and `source_episode`, the number its file holds). A derived
dataset's `recording` says how it was made (`derived`), so `record --resume` refuses to record into it.

The output is written into a temporary folder beside it and renamed into place when complete: a kill
leaves no output (only the temporary, which the next write there removes) or a complete one.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from qrkit.files import LOCK_FILE, TEMP_SUFFIX, exclusive, fsync_directory, write_atomically
from qrkit.log import dataset as ds
from qrkit.log.messages import STEP
from qrkit.log.reader import LogError
from qrkit.log.writer import IMPORTED
from qrkit.provenance import provenance
from qrkit.seeding import MAX_SEED

SHARED_FIELDS = ("config", "actions", "sensors", "topics", "episode_format_version")
"""What every source of a merge must share: the task, the action table, the sensors, the topics logged and
the episode format (the recording policies and seeds may differ: each source's is kept in `sources`)."""
PARTIAL_MARK = ".qrkit-partial"
"""The file that marks a folder as a dataset being written by qrkit (so a leftover one may be removed)."""
SPLIT_STREAM = 11
"""A split's draw comes from the generator seeded with (seed, SPLIT_STREAM)."""


def merge(sources: Sequence[ds.Dataset], out: str | Path, *, overwrite: bool = False,
          on_episode: Callable[[dict[str, Any]], None] | None = None) -> ds.Dataset:
    """One dataset at `out` holding every episode of `sources`, in order; refused in one line, naming the field,
    when the sources do not share `SHARED_FIELDS` or when imported bags would mix with simulated episodes.
    `on_episode` hears each new row as its file is written."""
    if not sources:
        raise ds.DatasetError("nothing to merge: give at least one dataset")
    first = sources[0]
    seen: set[tuple[Path, str]] = set()
    for source in sources:  # parts of one folder may merge (e.g. two `where`s), an episode only once
        for row in source.rows:
            key = (source.root.resolve(), row["file"])
            if key in seen:
                raise ds.DatasetError(f"{source.root}: episode {row['episode']} is given twice; each episode "
                                      "may be merged once")
            seen.add(key)
    for other in sources[1:]:
        for name in SHARED_FIELDS:
            if other.info.get(name) != first.info.get(name):
                raise ds.DatasetError(f"{other.root}: its {name} differs from {first.root}'s; only datasets of one "
                                      "task, action table, sensors, topics and episode format merge")
        if _imported(other) != _imported(first):
            raise ds.DatasetError(f"{other.root}: {'an imported bag' if _imported(other) else 'simulated'}, "
                                  f"{first.root} {'an imported bag' if _imported(first) else 'simulated'}: "
                                  "imported bags merge only with imported bags")
    _write(out, {"": list(sources)}, "merge", overwrite=overwrite, on_episode=on_episode)
    return ds.open_dataset(out)


def save(dataset: ds.Dataset, out: str | Path, *, overwrite: bool = False, how: str = "filter",
         on_episode: Callable[[dict[str, Any]], None] | None = None) -> ds.Dataset:
    """`dataset`'s rows (all of a folder, or the part that `where` or `split` kept) as a dataset of their own."""
    _write(out, {"": [dataset]}, how, overwrite=overwrite, on_episode=on_episode)
    return ds.open_dataset(out)


SPLIT_PARTS = ("train", "val")
"""The two datasets `save_split` writes in its folder."""


def split(dataset: ds.Dataset, fraction: float, seed: int) -> tuple[ds.Dataset, ds.Dataset]:
    """`dataset`'s episodes in two parts, the first with round(fraction × N) of them, drawn by episode with a
    generator seeded by (seed, SPLIT_STREAM): the same split for the same seed on any machine. Each part keeps
    the episode order."""
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction < 1:
        raise ds.DatasetError(f"the split fraction must be between 0 and 1 (exclusive), got {fraction!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ds.DatasetError(f"the split seed must be an integer in [0, {MAX_SEED}], got {seed!r}")
    count = round(fraction * len(dataset.rows))
    chosen = set(np.random.default_rng([seed, SPLIT_STREAM]).permutation(len(dataset.rows))[:count].tolist())
    first = [row for k, row in enumerate(dataset.rows) if k in chosen]
    second = [row for k, row in enumerate(dataset.rows) if k not in chosen]
    return ds.Dataset(dataset.root, dataset.info, first), ds.Dataset(dataset.root, dataset.info, second)


def save_split(dataset: ds.Dataset, out: str | Path, fraction: float, seed: int, *, overwrite: bool = False,
               on_episode: Callable[[dict[str, Any]], None] | None = None) -> tuple[ds.Dataset, ds.Dataset]:
    """`split`, written as the datasets `out`/train and `out`/val, which appear together or not at all."""
    parts = split(dataset, fraction, seed)
    empty = [name for name, part in zip(SPLIT_PARTS, parts) if not part.rows]
    if empty:
        raise ds.DatasetError(f"a fraction of {fraction} of {len(dataset.rows)} episodes leaves {empty[0]} empty")
    _write(out, {name: [part] for name, part in zip(SPLIT_PARTS, parts)}, "split", overwrite=overwrite,
           on_episode=on_episode)
    opened = [ds.open_dataset(Path(out) / name) for name in SPLIT_PARTS]
    return opened[0], opened[1]


def _imported(dataset: ds.Dataset) -> bool:
    recording = dataset.info.get("recording")
    return isinstance(recording, dict) and IMPORTED in recording


def _write(out: str | Path, layout: dict[str, list[ds.Dataset]], how: str, *, overwrite: bool,
           on_episode: Callable[[dict[str, Any]], None] | None) -> None:
    """Write a dataset in each folder of `layout` (relative to `out`; "" for `out` itself) from its sources,
    in a temporary folder that is renamed to `out` once everything is written."""
    out = Path(out)
    sources = [source for part in layout.values() for source in part]
    for source in sources:
        mine, theirs = out.resolve(), source.root.resolve()
        if mine.is_relative_to(theirs) or theirs.is_relative_to(mine):
            raise ds.DatasetError(f"{out}: {'inside' if mine.is_relative_to(theirs) else 'holds'} the source "
                                  f"{source.root}; write the new dataset elsewhere")
    if not any(source.rows for source in sources):
        raise ds.DatasetError(f"no episodes to write to {out} (the sources, or the part kept, hold none)")
    _check_target(out, list(layout), overwrite)
    temp = out.with_name(out.name + TEMP_SUFFIX)
    _remove_partial(temp, list(layout))
    try:
        temp.mkdir()  # atomic: of two writers of one output, one makes the folder, the other stops here
    except FileExistsError:
        raise ds.DatasetError(f"{temp}: another qrkit dataset command is writing {out}; wait for it") from None
    except OSError as exc:
        raise ds.DatasetError(f"{out}: cannot write the dataset ({exc.strerror or exc})") from None
    try:
        with exclusive(temp, "qrkit dataset"):
            (temp / PARTIAL_MARK).touch()
            for part, part_sources in layout.items():
                _write_dataset(temp / part, part_sources, how, on_episode)
            (temp / PARTIAL_MARK).unlink()
            (temp / LOCK_FILE).unlink()  # the output carries no lock file; the folder is renamed next
            fsync_directory(temp)
            _replace(temp, out)
    except OSError as exc:
        shutil.rmtree(temp, ignore_errors=True)  # ours: this process made it
        raise ds.DatasetError(f"{out}: cannot write the dataset ({exc.strerror or exc})") from None
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        raise


def _write_dataset(root: Path, sources: list[ds.Dataset], how: str,
                   on_episode: Callable[[dict[str, Any]], None] | None) -> None:
    (root / ds.DATA).mkdir(parents=True)
    (root / ds.INFO.parent).mkdir()
    rows: list[dict[str, Any]] = []
    for index, source in enumerate(sources):
        for row in source.rows:
            rows.append(_copy_episode(source, row, root, len(rows), index))
            if on_episode is not None:
                on_episode(rows[-1])
    write_atomically(root / ds.EPISODES, "".join(json.dumps(row, sort_keys=True) + "\n" for row in rows).encode())
    write_atomically(root / ds.INFO, _info(sources, how, rows))


def _copy_episode(source: ds.Dataset, row: dict[str, Any], folder: Path, number: int, index: int) -> dict[str, Any]:
    """The source row's file, checked against the row, written as episode `number`; its new row."""
    path = source.root / row["file"]
    try:
        data = source.episode_bytes(row)
        log = source.parse(row, data, (STEP,))  # the episode and seed it holds, against the row's
    except LogError as exc:
        raise ds.DatasetError(str(exc)) from None
    held = (int(log.steps[-1]), log.outcomes[-1]) if log.steps is not None and log.outcomes else None
    if held != (row["steps"], row["outcome"]):
        raise ds.DatasetError(f"{path}: holds steps and outcome {held}, {ds.EPISODES} says {row['steps']} and "
                              f"{row['outcome']}; `qrkit info {source.root}` says more")
    file = ds.episode_file(number)
    with open(folder / file, "xb") as stream:
        stream.write(data)
        stream.flush()
        os.fsync(stream.fileno())
    return {**row, "episode": number, "file": str(file), "source": index, "source_episode": ds.held_episode(row)}


def _info(sources: Sequence[ds.Dataset], how: str, rows: list[dict[str, Any]]) -> bytes:
    first = sources[0].info
    stamp = provenance()
    recording: dict[str, Any] = {"derived": how}
    if _imported(sources[0]):  # what verify and export read to know there is no world to re-simulate
        recording[IMPORTED] = first["recording"][IMPORTED]
    info = {key: first[key] for key in ("format", "format_version", *SHARED_FIELDS) if key in first}
    info.update(qrkit_version=stamp["qrkit_version"], provenance=stamp, recording=recording, totals=ds.totals(rows),
                sources=[{"dataset": str(source.root), "episodes": len(source.rows),
                          **{key: source.info.get(key) for key in ("recording", "qrkit_version", "provenance")},
                          **({"sources": _shallow(source.info["sources"])} if "sources" in source.info else {})}
                         for source in sources])
    return (json.dumps(info, indent=2, sort_keys=True) + "\n").encode()


def _shallow(sources: Any) -> list[Any]:
    """A source's own sources, one level deep (their datasets and recordings): a merge of merges stays flat."""
    if not isinstance(sources, list):
        return []
    return [{key: entry.get(key) for key in ("dataset", "episodes", "recording")} for entry in sources[:1000]
            if isinstance(entry, dict)]


def _check_target(out: Path, parts: list[str], overwrite: bool) -> None:
    if out.is_symlink():
        raise ds.DatasetError(f"{out}: a symlink; qrkit writes a new dataset only into a folder of its own")
    if not out.exists():
        if not out.parent.is_dir():
            raise ds.DatasetError(f"{out}: no folder {out.parent} to write into")
        return
    if not overwrite:
        raise ds.DatasetError(f"{out}: exists; choose another --out or pass --overwrite")
    if not out.is_dir() or not all(_derived(out / part) for part in parts):
        raise ds.DatasetError(f"{out}: not what qrkit dataset writes there (a recording is replaced only by `qrkit "
                              "record --overwrite`); --overwrite replaces only that")
    foreign = _foreign(out, parts)
    if foreign is not None:
        raise ds.DatasetError(f"{out}: holds {foreign}, which qrkit did not write; --overwrite leaves it alone, "
                              "so move it or choose another --out")


def _derived(root: Path) -> bool:
    """Whether `root` is a dataset that `qrkit dataset` wrote (its recording says `derived`)."""
    try:
        recording = ds.read_info(root).get("recording")
    except ds.DatasetError:
        return False
    return isinstance(recording, dict) and "derived" in recording


def _foreign(root: Path, parts: list[str], *, writing: bool = False) -> str | None:
    """The first entry of `root` that is not a folder or file of the datasets in `parts` (their info, index and
    listed episodes), or None."""
    folders, files = set(), {Path(PARTIAL_MARK), Path(LOCK_FILE)} if writing else set()
    for part in parts:
        try:
            rows = ds.read_rows(root / part)
        except ds.DatasetError:
            rows = []
        folders |= {Path(part), Path(part) / ds.DATA, Path(part) / ds.INFO.parent}
        files |= {Path(part) / ds.INFO, Path(part) / ds.EPISODES}
        files |= {Path(part) / row["file"] for row in rows if not ds.row_problems(row)}
    for path in sorted(root.rglob("*")):
        relative = path.relative_to(root)
        being_written = (writing and path.is_file() and relative.parent.name == ds.DATA.name
                         and ds.episode_number(relative.name) is not None)  # copied, not listed yet
        if path.is_symlink() or (relative not in (folders if path.is_dir() else files) and not being_written):
            return str(relative)
    return None


def _replace(temp: Path, out: Path) -> None:
    """Rename the complete output into place; an existing one (checked to hold only qrkit's files) goes
    aside first and is removed once the new one is there."""
    aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.qrkit-replaced-", dir=out.parent)) if out.exists() else None
    if aside is not None:
        os.replace(out, aside / out.name)
    os.replace(temp, out)
    fsync_directory(out.parent)
    if aside is not None:
        shutil.rmtree(aside)


def _remove_partial(temp: Path, parts: list[str]) -> None:
    """A temporary output that qrkit left (it holds the mark, or qrkit's files only) is removed."""
    if not os.path.lexists(temp):
        return
    if temp.is_symlink() or not temp.is_dir() or _foreign(temp, parts, writing=True) is not None:
        raise ds.DatasetError(f"{temp}: exists and is not an output qrkit was writing; move it")
    with exclusive(temp, "qrkit dataset"):  # a writer still at work holds it: one line naming its pid
        shutil.rmtree(temp)

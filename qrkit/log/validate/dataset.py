"""A dataset folder: meta/info.json, meta/episodes.jsonl, each row's file against its row, strays.

Each row's file is checked for size and sha256 against its row, then as an episode, whose episode,
seed, steps, outcome and config must be what the row and info.json say, and which has the optional
/qrkit/quantiles topic exactly when info.json lists it; the totals in info.json must be the rows' sums.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

from qrkit.errors import QrkitError
from qrkit.files import TEMP_SUFFIX, read_regular
from qrkit.log import dataset as ds
from qrkit.log import messages as msg
from qrkit.log.reader import MAX_EPISODE_BYTES
from qrkit.log.validate.episode import inspect_bytes, inspect_episode
from qrkit.log.validate.reports import DatasetReport, EpisodeReport, TopicStats


def inspect_dataset(root: str | Path) -> DatasetReport:
    root = Path(root)
    report = DatasetReport(root=root)
    problems = report.problems
    if not root.is_dir():
        problems.append(f"{root}: {'not a folder' if root.exists() else 'no such folder'}")
        return report
    try:
        report.info = ds.read_info(root)
    except ds.DatasetError as exc:
        problems.append(str(exc))
    try:
        rows = ds.read_rows(root)
        if os.path.lexists(root / ds.EPISODES):
            text = read_regular(root / ds.EPISODES, limit=ds.MAX_INDEX_BYTES, inside=root)
            if text and not text.endswith(b"\n"):
                problems.append(f"{root / ds.EPISODES}: the last line is cut short (an interrupted append)")
    except QrkitError as exc:
        problems.append(str(exc))
        rows = []
    listed: set[int] = set()
    for index, row in enumerate(rows):
        if _check_row(root, index, row, listed, problems):
            _check_row_file(root, row, report)
        _add_to_totals(report, row)
    report.episodes = len(rows)
    report.success_rate = report.outcomes["success"] / len(rows) if rows else None
    _check_data_folder(root, listed, bool(rows), report)
    if report.info is not None:
        _check_info(root, report, rows)
    return report


def inspect_path(path: str | Path) -> DatasetReport | EpisodeReport:
    """A dataset report for a folder, an episode report for anything else."""
    path = Path(path)
    return inspect_dataset(path) if path.is_dir() else inspect_episode(path)


def _check_row(root: Path, index: int, row: Any, listed: set[int], problems: list[str]) -> bool:
    """Whether the row is well-formed and its episode not listed before (then its file is checked)."""
    where = f"{root / ds.EPISODES}: row {index + 1}"
    mine = ds.row_problems(row)
    problems.extend(f"{where}: {text}" for text in mine)
    if mine:
        return False
    if row["episode"] in listed:
        problems.append(f"{where}: episode {row['episode']} is listed twice")
        return False
    listed.add(row["episode"])
    return True


def _check_row_file(root: Path, row: dict[str, Any], report: DatasetReport) -> None:
    path = root / row["file"]
    try:
        if not os.path.lexists(path):
            raise QrkitError(f"{path}: missing (listed in {ds.EPISODES})")
        data = read_regular(path, limit=MAX_EPISODE_BYTES, inside=root)
    except QrkitError as exc:
        report.episode_reports.append(EpisodeReport(path=path, problems=[str(exc)]))
        report.problems.append(str(exc))
        return
    mine: list[str] = []
    if len(data) != row["bytes"]:
        mine.append(f"{path}: {len(data)} bytes, {ds.EPISODES} says {row['bytes']}")
    digest = hashlib.sha256(data).hexdigest()
    if digest != row["sha256"]:
        mine.append(f"{path}: sha256 {digest} does not match {ds.EPISODES} ({row['sha256']})")
    episode = inspect_bytes(path, data)
    mine += episode.problems
    checks = (("episode", episode.episode, ds.held_episode(row)), ("seed", episode.episode_seed, row["seed"]),
              ("steps", episode.steps, row["steps"]), ("outcome", episode.outcome, row["outcome"]))
    for key, found, stated in checks:
        if found is not None and found != stated:
            mine.append(f"{path}: holds {key} {found!r}, {ds.EPISODES} says {stated!r}")
    if report.info is not None and "config" in episode.metadata:
        try:
            same = json.loads(episode.metadata["config"]) == report.info.get("config")
        except (ValueError, RecursionError):
            same = True  # already reported by the episode check
        if not same:
            mine.append(f"{path}: recorded with a different config than {ds.INFO} describes")
    if report.info is not None and isinstance(report.info.get("topics"), dict) and episode.topics:
        listed = msg.QUANTILES in report.info["topics"]
        if listed != (msg.QUANTILES in episode.topics):
            mine.append(f"{path}: has {'no' if listed else 'a'} {msg.QUANTILES} topic, {ds.INFO} "
                        f"{'lists' if listed else 'does not list'} it")
    episode.problems = mine
    report.episode_reports.append(episode)
    report.problems.extend(mine)
    for topic, stats in episode.topics.items():
        total = report.topics.setdefault(topic, TopicStats(stats.type, stats.message_encoding))
        total.count += stats.count


def _add_to_totals(report: DatasetReport, row: Any) -> None:
    if not isinstance(row, dict):
        return
    for key in ("steps", "bytes"):
        if isinstance(row.get(key), int) and not isinstance(row.get(key), bool):
            setattr(report, key, getattr(report, key) + row[key])
    if row.get("outcome") in report.outcomes:
        report.outcomes[row["outcome"]] += 1


def _check_data_folder(root: Path, listed: set[int], have_rows: bool, report: DatasetReport) -> None:
    """Files in data/ that no row lists, and episodes missing between the listed ones.

    A stopped recording leaves unfinished episodes (temporaries, or gaps where a later episode
    finished first); resuming it records them. That is a note, not a problem: the rows present
    still describe complete files. A finished episode file that no row lists (stopped between the
    rename and the append) is one too: resuming checks it and lists it. Other files are not the
    dataset's; qrkit leaves them alone.
    """
    data = root / ds.DATA
    if not data.is_dir() or data.is_symlink():
        if have_rows or os.path.lexists(data):
            report.problems.append(f"{data}: {'a symlink, not a folder' if data.is_symlink() else 'missing'}")
        return
    lost, unlisted, foreign = set(range(max(listed) + 1 if listed else 0)) - listed, [], []
    for path in sorted(data.iterdir()):
        name = path.name.removesuffix(TEMP_SUFFIX)
        number = ds.episode_number(name)
        if number is None or number in listed:
            if number is None:
                foreign.append(path.name)
            continue
        if path.name.endswith(TEMP_SUFFIX):
            lost.add(number)
        else:
            unlisted.append(path.name)
            lost.discard(number)
    if lost:
        shown = ", ".join(map(str, sorted(lost)[:5])) + (", …" if len(lost) > 5 else "")
        report.notes.append(f"{root}: {len(lost)} episode(s) in flight were lost when a recording stopped "
                            f"(episode {shown}); `qrkit record --resume` records them")
    if unlisted:
        report.notes.append(f"{data}: {', '.join(unlisted[:3])}{', …' if len(unlisted) > 3 else ''} finished but "
                            f"not listed (a recording stopped before listing it); `qrkit record --resume` checks "
                            "and lists it")
    if foreign:
        report.notes.append(f"{data}: {', '.join(foreign[:3])}{', …' if len(foreign) > 3 else ''} "
                            "not part of the dataset (left alone)")


def _check_info(root: Path, report: DatasetReport, rows: list[Any]) -> None:
    info, where, problems = report.info, root / ds.INFO, report.problems
    assert info is not None  # checked by the caller
    version = info.get("episode_format_version")
    if version not in msg.READABLE_VERSIONS or isinstance(version, bool):
        problems.append(f"{where}: episode format version {version!r} "
                        f"(this qrkit reads {', '.join(map(str, msg.READABLE_VERSIONS))})")
    elif info.get("topics") not in (msg.topic_types(False, version), msg.topic_types(True, version)):
        problems.append(f"{where}: 'topics' is not qrkit's topic list for episode format {version}")
    totals = info.get("totals")
    if not isinstance(totals, dict):
        problems.append(f"{where}: no 'totals'")
        return
    wrong = _differences(totals, _totals(rows))
    if wrong and rows and not _differences(totals, _totals(rows[:-1])):
        report.notes.append(f"{where}: the totals lag the last row (a recording stopped between listing an "
                            "episode and updating them); `qrkit record --resume` rewrites them")
        return
    problems.extend(f"{where}: totals.{key} is {totals.get(key)!r}, the rows give {value!r}" for key, value in wrong)


def _totals(rows: list[Any]) -> dict[str, Any]:
    """What info.json's totals should say for `rows` (as `inspect_dataset` counts them)."""
    report = DatasetReport(root=Path())
    for row in rows:
        _add_to_totals(report, row)
    return {"episodes": len(rows), "steps": report.steps, "outcomes": report.outcomes,
            "success_rate": report.outcomes["success"] / len(rows) if rows else None, "bytes": report.bytes}


def _differences(stated: dict[str, Any], found: dict[str, Any]) -> list[tuple[str, Any]]:
    wrong = []
    for key, value in found.items():
        said = stated.get(key)
        if key == "success_rate" and isinstance(said, (int, float)) and value is not None:
            same = math.isclose(said, value, rel_tol=1e-9, abs_tol=1e-12)
        else:
            same = said == value
        if not same:
            wrong.append((key, value))
    return wrong

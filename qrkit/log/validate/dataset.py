"""A dataset folder: meta/info.json, meta/episodes.jsonl, each row's file against its row, strays.

Each row's file is checked for size and sha256 against its row, then as an episode, whose episode,
seed, steps, outcome and config must be what the row and info.json say, and which has the optional
/qrkit/quantiles topic exactly when info.json lists it; the totals in info.json must be the rows' sums.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

from qrkit.files import TEMP_SUFFIX
from qrkit.log import dataset as ds
from qrkit.log import messages as msg
from qrkit.log.validate.episode import inspect_bytes, inspect_episode
from qrkit.log.validate.reports import DatasetReport, EpisodeReport, TopicStats
from qrkit.log.writer import FORMAT_VERSION
from qrkit.sim import OUTCOMES

_ROW_FIELDS: dict[str, tuple[type, ...]] = {
    "episode": (int,), "file": (str,), "seed": (int,), "steps": (int,), "return": (int, float),
    "outcome": (str,), "path_length": (int, float), "start_goal_distance": (int, float), "bytes": (int,),
    "sha256": (str,),
}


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
        text = (root / ds.EPISODES).read_text() if (root / ds.EPISODES).exists() else ""
        if text and not text.endswith("\n"):
            problems.append(f"{root / ds.EPISODES}: the last line is cut short (an interrupted append)")
    except (ds.DatasetError, OSError, UnicodeDecodeError) as exc:
        problems.append(str(exc) if isinstance(exc, ds.DatasetError) else f"{root / ds.EPISODES}: unreadable ({exc})")
        rows = []
    listed: set[str] = set()
    for index, row in enumerate(rows):
        good = _check_row(root, index, row, listed, problems)
        if good:
            _check_row_file(root, row, report)
        _add_to_totals(report, row)
    report.episodes = len(rows)
    report.success_rate = report.outcomes["success"] / len(rows) if rows else None
    _check_strays(root, listed, bool(rows), problems)
    if report.info is not None:
        _check_info(root, report)
    return report


def inspect_path(path: str | Path) -> DatasetReport | EpisodeReport:
    """A dataset report for a folder, an episode report for anything else."""
    path = Path(path)
    return inspect_dataset(path) if path.is_dir() else inspect_episode(path)


def _check_row(root: Path, index: int, row: Any, listed: set[str], problems: list[str]) -> bool:
    """Whether the row has every field, of the right type, and names a file in data/."""
    where = f"{root / ds.EPISODES}: row {index + 1}"
    if not isinstance(row, dict):
        problems.append(f"{where}: not a JSON object")
        return False
    if isinstance(row.get("file"), str):
        if row["file"] in listed:
            problems.append(f"{where}: file {row['file']!r} is listed twice")
            return False
        listed.add(row["file"])
    good = True
    for key, types in _ROW_FIELDS.items():
        value = row.get(key)
        if key not in row:
            problems.append(f"{where}: no {key!r}")
            good = False
        elif not isinstance(value, types) or isinstance(value, bool):
            problems.append(f"{where}: {key!r} is {value!r}")
            good = False
    if not good:
        return False
    if row["episode"] != index:
        problems.append(f"{where}: episode {row['episode']}, expected {index} (rows number the episodes 0, 1, 2, …)")
    if row["outcome"] not in OUTCOMES:
        problems.append(f"{where}: outcome {row['outcome']!r} is not one of {', '.join(OUTCOMES)}")
    file = Path(row["file"])
    if file.is_absolute() or file.parent != ds.DATA or file.suffix != ".mcap":
        problems.append(f"{where}: file {row['file']!r} is not an .mcap file in {ds.DATA}/")
        return False
    if row["file"] != str(ds.episode_file(row["episode"])):
        problems.append(f"{where}: file {row['file']!r}, expected {str(ds.episode_file(row['episode']))!r}")
    return True


def _check_row_file(root: Path, row: dict[str, Any], report: DatasetReport) -> None:
    path = root / row["file"]
    try:
        data = path.read_bytes()
    except OSError as exc:
        text = f"missing (listed in {ds.EPISODES})" if isinstance(exc, FileNotFoundError) else \
            f"cannot read ({exc.strerror or exc})"
        report.episode_reports.append(EpisodeReport(path=path, problems=[f"{path}: {text}"]))
        report.problems.append(f"{path}: {text}")
        return
    mine: list[str] = []
    if len(data) != row["bytes"]:
        mine.append(f"{path}: {len(data)} bytes, {ds.EPISODES} says {row['bytes']}")
    digest = hashlib.sha256(data).hexdigest()
    if digest != row["sha256"]:
        mine.append(f"{path}: sha256 {digest} does not match {ds.EPISODES} ({row['sha256']})")
    episode = inspect_bytes(path, data)
    mine += episode.problems
    checks = (("episode", episode.episode, row["episode"]), ("seed", episode.episode_seed, row["seed"]),
              ("steps", episode.steps, row["steps"]), ("outcome", episode.outcome, row["outcome"]))
    for key, found, stated in checks:
        if found is not None and found != stated:
            mine.append(f"{path}: holds {key} {found!r}, {ds.EPISODES} says {stated!r}")
    if report.info is not None and "config" in episode.metadata:
        try:
            same = json.loads(episode.metadata["config"]) == report.info.get("config")
        except ValueError:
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


def _check_strays(root: Path, listed: set[str], have_rows: bool, problems: list[str]) -> None:
    data = root / ds.DATA
    if not data.is_dir():
        if have_rows:
            problems.append(f"{data}: missing")
        return
    for path in sorted(data.iterdir()):
        if str(path.relative_to(root)) in listed:
            continue
        if path.name.endswith(TEMP_SUFFIX):
            problems.append(f"{path}: unfinished episode file left by an interrupted recording "
                            f"(resuming the recording removes it)")
        else:
            problems.append(f"{path}: not listed in {ds.EPISODES}")


def _check_info(root: Path, report: DatasetReport) -> None:
    info, where, problems = report.info, root / ds.INFO, report.problems
    if info.get("episode_format_version") != FORMAT_VERSION:
        problems.append(f"{where}: episode format version {info.get('episode_format_version')!r} "
                        f"(this qrkit reads {FORMAT_VERSION})")
    if info.get("topics") not in (msg.topic_types(quantiles=False), msg.topic_types(quantiles=True)):
        problems.append(f"{where}: 'topics' is not qrkit's topic list")
    totals = info.get("totals")
    if not isinstance(totals, dict):
        problems.append(f"{where}: no 'totals'")
        return
    found = {"episodes": report.episodes, "steps": report.steps, "outcomes": report.outcomes,
             "success_rate": report.success_rate, "bytes": report.bytes}
    for key, value in found.items():
        stated = totals.get(key)
        if key == "success_rate" and isinstance(stated, (int, float)) and value is not None:
            same = math.isclose(stated, value, rel_tol=1e-9, abs_tol=1e-12)
        else:
            same = stated == value
        if not same:
            problems.append(f"{where}: totals.{key} is {stated!r}, the rows give {value!r}")

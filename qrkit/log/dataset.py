"""The dataset folder people share: meta/info.json, meta/episodes.jsonl and one MCAP per episode.

Crash safety: an episode is written under a temporary name, fsynced and renamed when complete, and
only then is its row appended to episodes.jsonl (and fsynced). A killed recording loses at most
the episodes in flight; the rows present always describe complete files.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from qrkit.errors import QrkitError, check_format
from qrkit.files import TEMP_SUFFIX

DATASET_FORMAT = "qrkit-dataset"
DATASET_FORMAT_VERSION = 1
INFO = Path("meta/info.json")
EPISODES = Path("meta/episodes.jsonl")
DATA = Path("data")


class DatasetError(QrkitError):
    """A dataset folder is missing, damaged or does not match what was asked."""


def episode_file(index: int) -> Path:
    return DATA / f"episode_{index:06d}.mcap"


def read_info(root: Path) -> dict[str, Any]:
    try:
        info = json.loads((root / INFO).read_text())
    except FileNotFoundError:
        raise DatasetError(f"{root}: not a qrkit dataset (no {INFO})") from None
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{root / INFO}: unreadable ({exc})") from None
    check_format(info, root / INFO, "dataset info file", DATASET_FORMAT, DATASET_FORMAT_VERSION, DatasetError)
    return info


def read_rows(root: Path) -> list[dict[str, Any]]:
    """The episode rows; a torn last line (a crash mid-append) is ignored."""
    try:
        text = (root / EPISODES).read_text()
    except FileNotFoundError:
        return []
    rows = []
    lines = text.split("\n")
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except ValueError:
            if number == len(lines):  # no trailing newline: the append was cut short
                break
            raise DatasetError(f"{root / EPISODES}: line {number} is not JSON") from None
    return rows


def append_row(root: Path, row: dict[str, Any]) -> None:
    with (root / EPISODES).open("a") as stream:
        stream.write(json.dumps(row, sort_keys=True) + "\n")
        stream.flush()
        os.fsync(stream.fileno())


def prepare(root: Path, *, resume: bool, overwrite: bool) -> None:
    """Make `root` ready for recording; refuses to touch a non-empty folder without consent."""
    if resume and overwrite:
        raise DatasetError("give either --resume or --overwrite, not both")
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root}: exists and is not a folder")
    non_empty = root.exists() and any(root.iterdir())
    if non_empty and overwrite:
        if not (root / INFO).exists():
            raise DatasetError(f"{root}: not a qrkit dataset; refusing to delete it for --overwrite")
        for part in (DATA, INFO.parent):
            shutil.rmtree(root / part, ignore_errors=True)
    elif non_empty and not resume:
        raise DatasetError(
            f"{root}: exists and is not empty; pass --resume to continue it or --overwrite to replace it"
        )
    elif non_empty and not (root / INFO).exists() and not _only_partials(root):
        raise DatasetError(f"{root}: not a qrkit dataset (no {INFO}); refusing to resume into it")
    (root / DATA).mkdir(parents=True, exist_ok=True)
    (root / INFO.parent).mkdir(parents=True, exist_ok=True)


def _only_partials(root: Path) -> bool:
    """What a recording killed before writing its first info.json leaves: empty folders and temporaries."""
    for path in root.rglob("*"):
        relative = path.relative_to(root)
        if path.is_dir():
            if relative not in (DATA, INFO.parent):
                return False
        elif relative.parent not in (DATA, INFO.parent) or not path.name.endswith(TEMP_SUFFIX):
            return False
    return True


def remove_strays(root: Path, rows: list[dict[str, Any]]) -> None:
    """Delete files no row describes: temporaries, and episodes renamed but never indexed."""
    indexed = {row["file"] for row in rows}
    for path in (root / DATA).iterdir():
        if str(path.relative_to(root)) not in indexed:
            path.unlink()

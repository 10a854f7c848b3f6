"""Output files that qrkit writes: checked before any work is done, replaced only as regular files."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from qrkit.errors import QrkitError


def output_file(path: str | Path, *, overwrite: bool, option: str = "--out") -> Path:
    """`path` if qrkit may write a file there, else a `QrkitError` saying why, in one line.

    The folder must exist; an existing entry is replaced only when `overwrite` is given and it is a
    regular file (never a symlink, device, FIFO or folder: replacing one would swap out something
    qrkit did not write).
    """
    path = Path(path)
    if not str(path) or path.name in ("", ".", ".."):
        raise QrkitError(f"{option} {str(path)!r}: not a file name")
    if not path.parent.is_dir():
        raise QrkitError(f"{path}: no folder {path.parent} to write into")
    if os.path.lexists(path):
        if path.is_symlink() or not path.is_file():
            raise QrkitError(f"{path}: exists and is not a regular file; choose another {option}")
        if not overwrite:
            raise QrkitError(f"{path}: exists; choose another {option} or pass --overwrite")
    return path


TEMP_SUFFIX = ".partial"
"""What a file is called while it is being written, before the rename that completes it."""


def fsync_directory(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def replacing(path: Path) -> Iterator[BinaryIO]:
    """A stream whose bytes replace `path` when the block ends, so that readers see the old or the
    new file, never a torn one. A failure leaves no temporary file behind; one to write raises a
    one-line `QrkitError`."""
    temp = path.with_name(path.name + TEMP_SUFFIX)
    try:
        with temp.open("wb") as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except OSError as exc:
        temp.unlink(missing_ok=True)
        raise QrkitError(f"{path}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    fsync_directory(path.parent)


def write_atomically(path: Path, data: bytes) -> None:
    """Replace `path` with `data` (see `replacing`)."""
    with replacing(path) as stream:
        stream.write(data)

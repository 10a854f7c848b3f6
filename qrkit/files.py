"""Output files that qrkit writes: checked before any work is done, replaced only as regular files."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from qrkit.errors import QrkitError
from qrkit.numbers import loads, why_unreadable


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
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise QrkitError(f"{path}: cannot write into {path.parent} (no permission, or a read-only file system)")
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
        if temp.is_symlink():  # a stranger's link under our temporary name: the link goes, not its target
            temp.unlink()
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW | os.O_CLOEXEC
        with os.fdopen(os.open(temp, flags, 0o644), "wb") as stream:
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


def open_own(path: Path, flags: int, *, error: type[QrkitError] = QrkitError) -> int:
    """A descriptor of `path` opened with `flags` (plus creation): a symlink or anything but a regular file is
    `error`, in one line, since writing through a stranger's link writes into whatever file it points at."""
    try:
        fd = os.open(path, flags | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise error(f"{path}: a symlink; qrkit does not write through links") from None
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise error(f"{path}: not a regular file; qrkit writes only its own files")
    return fd


def open_appending(path: Path, *, error: type[QrkitError] = QrkitError) -> BinaryIO:
    """`path` opened to append to, created if missing (`open_own`)."""
    return os.fdopen(open_own(path, os.O_WRONLY | os.O_APPEND, error=error), "ab")


def write_atomically(path: Path, data: bytes) -> None:
    """Replace `path` with `data` (see `replacing`)."""
    with replacing(path) as stream:
        stream.write(data)


def open_regular(path: str | Path, *, limit: int, inside: Path | None = None,
                 error: type[QrkitError] = QrkitError) -> BinaryIO:
    """`path` opened for reading, if it is a regular file of at most `limit` bytes; else `error`, in one line.

    Files qrkit reads may come from a stranger: a FIFO would block the read forever, a device such as
    /dev/zero never ends, and a symlink can lead anywhere. With `inside`, the path (symlinks
    followed) must lie in that folder: a dataset's rows and a run's pointers cannot name other files.
    """
    path = Path(path)
    if inside is not None:
        try:
            real, folder = path.resolve(), Path(inside).resolve()
        except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop
            raise error(f"{path}: cannot resolve ({exc})") from None
        if not real.is_relative_to(folder):
            raise error(f"{path}: leads outside {inside}; refusing to read it")
    try:
        # O_NONBLOCK: opening a FIFO for reading would otherwise wait for a writer.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{path}: not a regular file")
        if info.st_size > limit:
            raise error(f"{path}: {info.st_size} bytes, more than the {limit} qrkit reads from such a file")
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | Path, *, limit: int, inside: Path | None = None,
                 error: type[QrkitError] = QrkitError) -> bytes:
    """The bytes of `path`, checked as `open_regular` checks it."""
    with open_regular(path, limit=limit, inside=inside, error=error) as stream:
        try:
            data = stream.read(limit + 1)
        except OSError as exc:
            raise error(f"{path}: cannot read ({exc.strerror or exc})") from None
    if len(data) > limit:  # it grew while being read
        raise error(f"{path}: more than the {limit} bytes qrkit reads from such a file")
    return data


def read_json(path: str | Path, *, limit: int, what: str, inside: Path | None = None,
              error: type[QrkitError] = QrkitError) -> Any:
    """A JSON file read as `read_regular` reads it, its numbers checked (`qrkit.numbers.loads`); every failure
    is one `error` line naming `what` it should be (and the field, for a number out of range)."""
    return parse_json(read_regular(path, limit=limit, inside=inside, error=error), path, what=what, error=error)


def parse_json(data: bytes, path: str | Path, *, what: str, error: type[QrkitError] = QrkitError) -> Any:
    """`data`, read from `path`, as `read_json` parses it: bytes checked once can be copied as they were."""
    try:
        return loads(data)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise error(f"{path}: not a readable {what} ({why_unreadable(exc)})") from None


LOCK_FILE = ".lock"
"""The file in a folder that qrkit writes that holds its exclusive lock and the writer's pid."""


@contextlib.contextmanager
def exclusive(folder: Path, what: str) -> Iterator[None]:
    """Hold `folder`'s lock for the block; another holder gives one line naming its pid.

    Two writers in one folder (two `record --resume`, two `train --resume`) would interleave their
    files. flock is released by the kernel when the process dies, so a killed writer leaves no
    stale lock, only the file (ignored, and taken over by the next writer); a clean exit removes it,
    so shared folders carry no trace of it.
    """
    path = folder / LOCK_FILE
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise QrkitError(f"{path}: cannot create the lock file ({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise QrkitError(f"{folder}: {what} is writing there (pid {holder}); wait for it or stop it") from None
        try:
            same = os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # locked a file that its holder removed on leaving: lock the one there now
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):  # before unlocking: the next holder locks a file that is there
            os.unlink(path)
        os.close(fd)

"""What a bag's files must be before `rosbags` opens them: it trusts its input more than qrkit may.

A FIFO or a device would block or stream forever, a ROS 1 reader reads the first line whole however
long it is, and compressed chunks are inflated whole before any message size is known. So every file
is checked to be regular and to start with its format's magic, and every chunk's declared inflated
size is bounded before a message is read.
"""

from __future__ import annotations

import os
import stat
import struct
from pathlib import Path
from typing import BinaryIO

from qrkit.interop.rosbag_steps import BagImportError

MAX_CHUNK_BYTES = 1 << 28
"""The most one compressed chunk of a bag may inflate to (256 MiB; recorders write a few MiB)."""
MAX_METADATA_BYTES = 1 << 20
_MAGIC = {".mcap": b"\x89MCAP0\r\n", ".db3": b"SQLite format 3\x00", ".bag": b"#ROSBAG V2.0\n"}
_ROS1_CHUNK = 0x05


def check_bag_files(bag: Path) -> None:
    """One line naming the file unless every file `bag` stands for is a regular file of its format."""
    if bag.is_dir():
        metadata = bag / "metadata.yaml"
        _regular(metadata)
        if metadata.stat().st_size > MAX_METADATA_BYTES:
            raise BagImportError(f"{metadata}: larger than {MAX_METADATA_BYTES >> 20} MiB: not a bag's metadata")
        files = [path for path in sorted(bag.iterdir()) if path.suffix in (".mcap", ".db3")]
    else:
        files = [bag]
    for path in files:
        _regular(path)
        magic = _MAGIC.get(path.suffix)
        if magic is None:
            raise BagImportError(f"{path}: not a bag file (a bag is a folder, or a .mcap, .db3 or .bag file)")
        with path.open("rb") as stream:
            if stream.read(len(magic)) != magic:
                raise BagImportError(f"{path}: does not start as a {path.suffix} file does")
        if path.suffix == ".mcap":
            _check_mcap_chunks(path)


def check_ros1_chunks(path: Path, positions: list[int]) -> None:
    """Each ROS 1 chunk's declared inflated size (its header's `size`), read at `positions` (from
    rosbags' index), bounded by `MAX_CHUNK_BYTES`."""
    with path.open("rb") as stream:
        for position in positions:
            stream.seek(position)
            fields = _ros1_header(stream, path, position)
            if fields.get("op") != bytes([_ROS1_CHUNK]) or len(fields.get("size", b"")) != 4:
                raise BagImportError(f"{path}: no chunk record at offset {position}")
            size = struct.unpack("<I", fields["size"])[0]
            if size > MAX_CHUNK_BYTES:
                raise BagImportError(f"{path}: a chunk at offset {position} inflates to {size} bytes "
                                     f"(at most {MAX_CHUNK_BYTES})")


def _regular(path: Path) -> None:
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        raise BagImportError(f"{path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        raise BagImportError(f"{path}: not a regular file")


def _check_mcap_chunks(path: Path) -> None:
    """Each chunk's inflated size as its own record and its zstd frame declare them (not as the summary's
    index does, which could lie), bounded by `MAX_CHUNK_BYTES`."""
    import zstandard
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with path.open("rb") as stream:
            summary = make_reader(stream).get_summary()
            if summary is None:
                raise BagImportError(f"{path}: an MCAP file without a summary (a recording cut short?); "
                                     "`mcap recover` rewrites it with one")
            for index in summary.chunk_indexes:
                stream.seek(index.chunk_start_offset)
                opcode, _, _, _, size, _, name_length = struct.unpack("<BQQQQII", stream.read(41))
                compression = stream.read(name_length)
                stream.read(8)  # the records' compressed length
                head = stream.read(18)  # a zstd frame header is at most 18 bytes
                if compression == b"zstd":
                    declared = zstandard.get_frame_parameters(head).content_size
                    size = max(size, declared if declared != zstandard.CONTENTSIZE_UNKNOWN else MAX_CHUNK_BYTES + 1)
                if opcode != 0x06 or size > MAX_CHUNK_BYTES:
                    raise BagImportError(f"{path}: the chunk at offset {index.chunk_start_offset} inflates to "
                                         f"{size} bytes (at most {MAX_CHUNK_BYTES})" if opcode == 0x06 else
                                         f"{path}: no chunk at offset {index.chunk_start_offset}")
    except (McapError, ValueError, EOFError, struct.error, KeyError, zstandard.ZstdError) as exc:
        raise BagImportError(f"{path}: not a readable ROS bag (its MCAP index: {type(exc).__name__}: {exc})") from None


def _ros1_header(stream: BinaryIO, path: Path, position: int) -> dict[str, bytes]:
    """The fields of the ROS 1 record header at the stream's position (name=value, each length-prefixed)."""
    head = stream.read(4)
    if len(head) != 4:
        raise BagImportError(f"{path}: the file ends inside the record at offset {position}")
    length = struct.unpack("<I", head)[0]
    if length > 1 << 16:  # a chunk header holds two short fields
        raise BagImportError(f"{path}: a record header of {length} bytes at offset {position}")
    data, fields, offset = stream.read(length), {}, 0
    while offset + 4 <= len(data):
        size = struct.unpack_from("<I", data, offset)[0]
        name, _, value = data[offset + 4: offset + 4 + size].partition(b"=")
        fields[name.decode("latin-1")] = value
        offset += 4 + size
    return fields

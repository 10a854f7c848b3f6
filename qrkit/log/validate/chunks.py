"""An MCAP chunk as the scan sees it: what its record says and holds, and inflating its data."""

from __future__ import annotations

from dataclasses import dataclass, field

import zstandard

try:  # qrkit writes zstd; lz4 is only needed to read files recompressed by other tools
    import lz4.frame as _lz4
except ImportError:  # pragma: no cover
    _lz4 = None

_MAX_CHUNK_SIZE = 1 << 30  # a larger uncompressed size is a damaged header, not a chunk to inflate


@dataclass
class Chunk:
    offset: int
    record_length: int  # including opcode and length prefix
    start_ns: int
    end_ns: int
    uncompressed_size: int
    compression: str
    compressed_size: int
    readable: bool = False
    message_times: tuple[int, int] | None = None  # (min, max) log time of the messages inside
    entries: dict[int, list[tuple[int, int]]] = field(default_factory=dict)  # channel → (log time, offset)
    index_offsets: dict[int, int] = field(default_factory=dict)  # channel → message index record offset
    index_end: int = 0


class UnreadableChunk(Exception):
    """A chunk's data does not give back its records; the message is the problem to report."""


def decompress(where: str, compression: str, compressed: memoryview, usize: int) -> bytes:
    """The chunk's uncompressed records (`usize` bytes); `where` names the chunk in the problem."""
    if usize > _MAX_CHUNK_SIZE:
        raise UnreadableChunk(f"{where} claims {usize} uncompressed bytes: the file is corrupt")
    try:
        if compression == "zstd":
            content_size = zstandard.frame_content_size(compressed)
            if content_size not in (-1, usize):
                raise UnreadableChunk(f"{where}: its zstd frame holds {content_size} bytes, the chunk says {usize}: "
                                      "the file is corrupt")
            raw = zstandard.ZstdDecompressor().decompress(compressed, max_output_size=usize)
        elif compression == "":
            raw = bytes(compressed)
        elif compression == "lz4" and _lz4 is not None:
            raw = _lz4.decompress(compressed)
        else:
            raise UnreadableChunk(f"{where} uses compression {compression!r}, which qrkit cannot read")
    except (zstandard.ZstdError, RuntimeError, ValueError) as exc:
        raise UnreadableChunk(f"{where} does not decompress ({compression}: {exc}): the file is corrupt") from None
    if len(raw) != usize:
        raise UnreadableChunk(f"{where} decompresses to {len(raw)} bytes, not the {usize} it says: the file is corrupt")
    return raw

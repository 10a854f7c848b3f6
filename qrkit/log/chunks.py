"""MCAP chunks, parsed once for both readers: the episode reader and the validator behind `qrkit info`.

The record layouts, the decompression (with its bounds) and the walk over a chunk's records live
here only. The mcap library parses every record of a chunk into Python objects; an episode read for
training needs only the bytes of three channels out of seven. Walking the decompressed chunk with
`struct.unpack_from` and slicing those payloads is what lets prefilling from logs keep up with
plain MCAP iteration (bench/bench_agent.py). The summary (chunk indexes, channels) still comes
from the mcap library; files without one are read with it too (`qrkit.log.reader`).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Iterator

import lz4.frame
import zstandard
from mcap.exceptions import McapError
from mcap.records import ChunkIndex

from qrkit.errors import QrkitError

CHUNK_OPCODE, MESSAGE_OPCODE = 0x06, 0x05
RECORD_HEADER = struct.Struct("<BQ")  # opcode, content length
CHUNK_HEADER = struct.Struct("<QQQII")  # start time, end time, uncompressed size, CRC, compression length
MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
MAX_CHUNK_SIZE = 1 << 30
"""A larger uncompressed size is a damaged header, not a chunk to inflate."""

# What damaged bytes can raise while being parsed (here, in the mcap library or in qrkit's CDR
# decoder); anything else is a bug.
DATA_ERRORS = (McapError, QrkitError, ValueError, EOFError, struct.error, zstandard.ZstdError, OverflowError,
               RuntimeError, KeyError, IndexError, TypeError, UnicodeDecodeError)


class UnreadableChunk(ValueError):
    """A chunk's data does not give back its records; the message is the problem to report."""


def decompress(where: str, compression: str, compressed: bytes | memoryview, usize: int) -> bytes:
    """The chunk's uncompressed records (`usize` bytes); `where` names the chunk in the problem."""
    if usize > MAX_CHUNK_SIZE:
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
        elif compression == "lz4":
            raw = _lz4(where, compressed, usize)
        else:
            raise UnreadableChunk(f"{where} uses compression {compression!r}, which qrkit cannot read")
    except (zstandard.ZstdError, RuntimeError, ValueError, OverflowError) as exc:
        if isinstance(exc, UnreadableChunk):
            raise
        raise UnreadableChunk(f"{where} does not decompress ({compression}: {exc}): the file is corrupt") from None
    if len(raw) != usize:
        raise UnreadableChunk(f"{where} decompresses to {len(raw)} bytes, not the {usize} it says: the file is corrupt")
    return raw


def _lz4(where: str, compressed: bytes | memoryview, usize: int) -> bytes:
    """An lz4 frame inflated at most to `usize` bytes: a small frame must not unpack to gigabytes."""
    decompressor = lz4.frame.LZ4FrameDecompressor()
    raw = decompressor.decompress(bytes(compressed), max_length=usize)
    if not decompressor.eof:
        raise UnreadableChunk(f"{where}: its lz4 frame is cut short or holds more than the {usize} bytes it says: "
                              "the file is corrupt")
    return raw


def chunk_records(raw: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, start, end) of each record in a decompressed chunk; the body is raw[start + 9:end].

    Raises ValueError naming the chunk offset where a record runs past the chunk's end.
    """
    pos, size = 0, len(raw)
    while pos < size:
        if pos + RECORD_HEADER.size > size:
            raise ValueError(f"a record header at chunk offset {pos} runs past the chunk's end")
        opcode, length = RECORD_HEADER.unpack_from(raw, pos)
        end = pos + RECORD_HEADER.size + length
        if end > size:
            raise ValueError(f"the record (opcode {opcode:#04x}) at chunk offset {pos} runs past the chunk's end")
        yield opcode, pos, end
        pos = end


def chunk_data(data: bytes | memoryview, offset: int, length: int) -> bytes:
    """The checked, uncompressed records of the chunk record at `offset` (`length` bytes) of `data`.

    Raises ValueError for a damaged chunk (no chunk there, a header or data overrunning the
    record, a size or CRC mismatch).
    """
    where = f"chunk at offset {offset}"
    raw = memoryview(data)[offset:offset + length]
    try:
        opcode, content = RECORD_HEADER.unpack_from(raw, 0)
        _, _, size, crc, name_length = CHUNK_HEADER.unpack_from(raw, RECORD_HEADER.size)
        at = RECORD_HEADER.size + CHUNK_HEADER.size
        compression = bytes(raw[at:at + name_length]).decode()
        (data_length,) = struct.unpack_from("<Q", raw, at + name_length)
    except (struct.error, UnicodeDecodeError):
        raise ValueError(f"{where}: unreadable header") from None
    if opcode != CHUNK_OPCODE:
        raise ValueError(f"offset {offset}: the chunk index points at no chunk")
    start = at + name_length + 8
    if start + data_length > min(len(raw), RECORD_HEADER.size + content):
        raise ValueError(f"{where}: its data overruns the record")
    records = decompress(where, compression, raw[start:start + data_length], size)
    if crc and zlib.crc32(records) != crc:
        raise ValueError(f"{where}: CRC mismatch")
    return records


def channel_payloads(data: bytes, chunk_indexes: Iterable[ChunkIndex], channel_ids: set[int],
                     start_ns: int | None = None, end_ns: int | None = None) -> dict[int, list[bytes]]:
    """Message payloads of `channel_ids` with log time in [start_ns, end_ns), in file order.

    `data` is the whole file. Raises ValueError for a damaged chunk (bad opcode, cut record, size
    or CRC mismatch).
    """
    payloads: dict[int, list[bytes]] = {channel: [] for channel in channel_ids}
    low = -1 if start_ns is None else start_ns
    high = 2**64 if end_ns is None else end_ns
    for index in chunk_indexes:
        if index.message_end_time < low or index.message_start_time >= high:
            continue
        if not channel_ids & index.message_index_offsets.keys():
            continue  # the chunk holds none of the wanted channels
        records = chunk_data(data, index.chunk_start_offset, index.chunk_length)
        try:
            for opcode, start, end in chunk_records(records):
                if opcode != MESSAGE_OPCODE:
                    continue
                body = start + RECORD_HEADER.size
                if end - body < MESSAGE_HEADER.size:
                    raise ValueError(f"the message record at chunk offset {start} is too short")
                channel, _, log_time, _ = MESSAGE_HEADER.unpack_from(records, body)
                if channel in payloads and low <= log_time < high:
                    payloads[channel].append(records[body + MESSAGE_HEADER.size:end])
        except (ValueError, struct.error) as exc:
            raise ValueError(f"chunk at offset {index.chunk_start_offset}: {exc}") from None
    return payloads

"""The payloads of a few channels, straight out of an indexed MCAP file's chunks.

The mcap library parses every record of a chunk into Python objects; an episode read for training
needs only the bytes of three channels out of seven. Walking the decompressed chunk with
`struct.unpack_from` and slicing those payloads is what lets prefilling from logs keep up with
plain MCAP iteration (bench/bench_agent.py). The summary (chunk indexes, channels) still comes
from the mcap library; files without one are read with it too (`qrkit.log.reader`).
"""

from __future__ import annotations

import struct
import zlib
from typing import IO

import lz4.frame
import zstandard

_CHUNK, _MESSAGE = 0x06, 0x05
_RECORD = struct.Struct("<BQ")  # opcode, content length
_CHUNK_HEADER = struct.Struct("<QQQII")  # start time, end time, uncompressed size, CRC, compression length
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def channel_payloads(stream: IO[bytes], chunk_indexes, channel_ids: set[int], start_ns: int | None = None,
                     end_ns: int | None = None) -> dict[int, list[bytes]]:
    """Message payloads of `channel_ids` with log time in [start_ns, end_ns), in file order.

    Raises ValueError for a damaged chunk (bad opcode, cut record, size or CRC mismatch).
    """
    payloads: dict[int, list[bytes]] = {channel: [] for channel in channel_ids}
    low = -1 if start_ns is None else start_ns
    high = 2**64 if end_ns is None else end_ns
    for index in chunk_indexes:
        if index.message_end_time < low or index.message_start_time >= high:
            continue
        if not channel_ids & index.message_index_offsets.keys():
            continue  # the chunk holds none of the wanted channels
        records = _chunk_records(stream, index)
        offset, end = 0, len(records)
        try:
            while offset < end:
                opcode, length = _RECORD.unpack_from(records, offset)
                offset += _RECORD.size
                if opcode == _MESSAGE:
                    channel, _, log_time, _ = _MESSAGE_HEADER.unpack_from(records, offset)
                    if channel in payloads and low <= log_time < high:
                        payloads[channel].append(records[offset + _MESSAGE_HEADER.size:offset + length])
                offset += length
        except struct.error:
            raise ValueError(f"chunk at offset {index.chunk_start_offset}: a record is cut short") from None
        if offset != end:
            raise ValueError(f"chunk at offset {index.chunk_start_offset}: the last record runs past the chunk")
    return payloads


def _chunk_records(stream: IO[bytes], index) -> bytes:
    stream.seek(index.chunk_start_offset)
    raw = stream.read(index.chunk_length)
    try:
        opcode, _ = _RECORD.unpack_from(raw, 0)
        _, _, size, crc, name_length = _CHUNK_HEADER.unpack_from(raw, _RECORD.size)
        at = _RECORD.size + _CHUNK_HEADER.size
        compression = raw[at:at + name_length].decode()
        (data_length,) = struct.unpack_from("<Q", raw, at + name_length)
    except (struct.error, UnicodeDecodeError):
        raise ValueError(f"chunk at offset {index.chunk_start_offset}: unreadable header") from None
    if opcode != _CHUNK:
        raise ValueError(f"offset {index.chunk_start_offset}: the chunk index points at no chunk")
    data = raw[at + name_length + 8:at + name_length + 8 + data_length]
    if compression == "zstd":
        records = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        records = lz4.frame.decompress(data)
    elif compression == "":
        records = data
    else:
        raise ValueError(f"chunk at offset {index.chunk_start_offset}: unknown compression {compression!r}")
    if len(records) != size:
        raise ValueError(f"chunk at offset {index.chunk_start_offset}: {len(records)} bytes, the header says {size}")
    if crc and zlib.crc32(records) != crc:
        raise ValueError(f"chunk at offset {index.chunk_start_offset}: CRC mismatch")
    return records

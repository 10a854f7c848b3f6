"""An MCAP chunk as the scan sees it: what its record says and holds (inflating it is `qrkit.log.chunks`)."""

from __future__ import annotations

from dataclasses import dataclass, field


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

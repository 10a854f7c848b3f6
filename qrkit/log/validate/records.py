"""The record-by-record scan of one MCAP file: what its bytes hold, and where they are damaged.

A loop of our own over the record classes of the `mcap` package, so that every record's offset is
known: the magic at both ends, the header, every chunk (decompression, uncompressed size, CRC, the
records inside), attachment CRCs, the data-section CRC when one was written, message indexes against
their chunk's messages, and the summary CRC. It keeps what the later checks need (definitions,
chunks, metadata, attachments, summary records, per-channel message counts, times and payloads).
Along the way each message is checked against the one before it on its channel: log times that go
backwards, sequence numbers that are not 0, 1, 2, …, publish times unequal to log times.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Callable
from typing import Any

from mcap import records as rec
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode

from qrkit.log import messages as msg
from qrkit.log.chunks import (
    CHUNK_HEADER,
    DATA_ERRORS,
    MESSAGE_HEADER,
    RECORD_HEADER,
    UnreadableChunk,
    chunk_records,
    decompress,
)
from qrkit.log.validate.chunks import Chunk

MAGIC = b"\x89MCAP0\r\n"

_FOOTER_RECORD_LENGTH = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
_FOOTER_PREFIX = bytes([Opcode.FOOTER]) + struct.pack("<Q", 20)


class Fatal(Exception):
    """The file cannot be parsed past this point."""


def opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"unknown (opcode {opcode:#04x})"


def _serialized_body(record: rec.McapRecord) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()[9:]


class Tally:
    """Problems that can repeat once per message, reported once with a count and the first case."""

    def __init__(self) -> None:
        self._seen: dict[str, tuple[int, str]] = {}

    def add(self, problem: str, detail: str) -> None:
        count, first = self._seen.get(problem, (0, detail))
        self._seen[problem] = (count + 1, first)

    def lines(self) -> list[str]:
        return [f"{problem} ({first})" if count == 1 else f"{problem} ({count} messages; first: {first})"
                for problem, (count, first) in self._seen.items()]


class ChannelState:
    __slots__ = ("count", "last_time", "topic", "decodable", "payloads", "times", "bound", "too_long")

    def __init__(self, topic: str, decodable: bool) -> None:
        self.count = 0
        self.last_time = -1
        self.topic = topic
        self.decodable = decodable  # a qrkit topic with qrkit's schema and encoding
        self.payloads: list[bytes] = []  # kept to decode each topic in one batch at the end
        self.times: list[int] = []
        # No qrkit message of any task is longer: a longer one is reported, and no more are kept.
        self.bound = msg.payload_bound(topic, None) if decodable else 0
        self.too_long = 0


class _DecodeFailure(Exception):
    """A chunk's contents (whose CRC matched) do not parse."""


_DATA_RECORDS: dict[int, str] = {
    Opcode.SCHEMA: "_schema_record", Opcode.CHANNEL: "_channel_record", Opcode.MESSAGE: "_unchunked_message",
    Opcode.CHUNK: "_chunk", Opcode.MESSAGE_INDEX: "_message_index_record", Opcode.METADATA: "_metadata_record",
    Opcode.ATTACHMENT: "_attachment_record", Opcode.DATA_END: "_data_end_record",
}
"""The handler of each record the data section may hold (header and footer aside)."""
_SUMMARY_RECORDS: dict[int, type[rec.McapRecord]] = {
    Opcode.SCHEMA: rec.Schema, Opcode.CHANNEL: rec.Channel, Opcode.STATISTICS: rec.Statistics,
    Opcode.CHUNK_INDEX: rec.ChunkIndex, Opcode.ATTACHMENT_INDEX: rec.AttachmentIndex,
    Opcode.METADATA_INDEX: rec.MetadataIndex, Opcode.SUMMARY_OFFSET: rec.SummaryOffset,
}


class RecordScan:
    """One file's records, read in order; `problems` collects what is wrong, in the order found.

    `decodable(channel, schema)` says which channels' message payloads to keep for decoding.
    """

    def __init__(self, data: bytes, decodable: Callable[[rec.Channel, rec.Schema | None], bool]) -> None:
        self.data = data
        self.view = memoryview(data)
        self.decodable = decodable
        self.problems: list[str] = []
        self.tally = Tally()
        self.fatal = False
        self.damaged = False  # some chunk's contents could not be read: counts are incomplete
        self.header: rec.Header | None = None
        self.schemas: dict[int, rec.Schema] = {}
        self.channels: dict[int, rec.Channel] = {}
        self.states: dict[int, ChannelState] = {}
        self.unchunked_messages = 0
        self.chunks: list[Chunk] = []
        self.last_chunk: Chunk | None = None
        self.metadata: list[tuple[int, int, rec.Metadata]] = []  # (offset, record length, record)
        self.attachments: list[tuple[int, int, rec.Attachment]] = []
        self.data_end: int | None = None  # offset just past the DataEnd record
        self.footer: rec.Footer | None = None
        self.summary: list[tuple[int, int, int, rec.McapRecord]] = []  # (offset, end, opcode, record)
        self.summary_trusted: bool | None = None  # None: its CRC is not checked yet
        self.min_time: int | None = None
        self.max_time: int | None = None

    def problem(self, text: str) -> None:
        self.problems.append(text)

    def run(self) -> bool:
        """Scan the file; False when it is no MCAP file at all, and there is nothing more to check.

        A file that cannot be parsed to its end sets `fatal`, with the reason among the problems.
        """
        data = self.data
        if not data:
            self.problem("empty file (0 bytes)")
        elif not data.startswith(MAGIC):
            if MAGIC.startswith(data):
                self.problem(f"truncated: only {len(data)} bytes")
            else:
                self.problem("not an MCAP file (it does not start with the MCAP magic bytes)")
        else:
            self._preload_definitions()
            try:
                self._scan()
            except Fatal as exc:
                self.fatal = True
                self.problem(str(exc))
            return True
        return False

    def _scan(self) -> None:
        data, pos, size = self.data, len(MAGIC), len(self.data)
        while True:
            if pos == size:
                raise Fatal(f"truncated: the file ends at offset {pos} without a footer")
            if pos + 9 > size:
                raise Fatal(f"truncated: the file ends inside a record header at offset {pos}")
            opcode = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            end = pos + 9 + length
            if end > size:
                raise Fatal(
                    f"truncated: the {opcode_name(opcode)} record at offset {pos} needs {length} bytes, "
                    f"only {size - pos - 9} remain"
                )
            if pos == len(MAGIC) and opcode != Opcode.HEADER:
                raise Fatal(f"the first record is a {opcode_name(opcode)} record, not a header")
            self._record(opcode, pos, end, self.view[pos + 9 : end])
            pos = end
            if opcode == Opcode.FOOTER:
                break
        if data[pos:] != MAGIC:
            self.problem(f"does not end with the MCAP magic bytes after the footer at offset {pos - 29}"
                         if len(data) - pos <= len(MAGIC) else
                         f"{len(data) - pos - len(MAGIC)} unexpected bytes at the end of the file")

    def _read(self, cls: type[Any], pos: int, body: memoryview, place: str = "offset") -> Any:
        # Any: mcap's record classes read with untyped static methods
        """Parse a record body with the mcap record class; it must fill the body (or pad it)."""
        try:
            record = cls.read(ReadDataStream(io.BytesIO(body)))
            canonical = _serialized_body(record)
        except DATA_ERRORS as exc:
            raise Fatal(f"malformed {cls.__name__} record at {place} {pos} ({type(exc).__name__}: {exc})") from None
        if cls is rec.Attachment:  # its writer computes the CRC afresh; the stored one is checked apart
            canonical, body = canonical[:-4], body[: len(canonical) - 4]
        if canonical != body[: len(canonical)]:
            raise Fatal(f"malformed {cls.__name__} record at {place} {pos} (its fields overrun the record)")
        return record

    def _record(self, opcode: int, pos: int, end: int, body: memoryview) -> None:
        if opcode != Opcode.MESSAGE_INDEX and self.last_chunk is not None:
            self.last_chunk = None  # a chunk's message indexes follow it directly
        if opcode == Opcode.HEADER:
            if self.header is not None:
                raise Fatal(f"a second header record at offset {pos}")
            self.header = self._read(rec.Header, pos, body)
        elif opcode == Opcode.FOOTER:
            self._footer(self._read(rec.Footer, pos, body), pos)
        elif self.data_end is not None:
            self._summary_record(opcode, pos, end, body)
        elif opcode in _DATA_RECORDS:
            getattr(self, _DATA_RECORDS[opcode])(pos, end, body)
        elif opcode in _SUMMARY_RECORDS:
            raise Fatal(f"a {opcode_name(opcode)} record in the data section at offset {pos}")
        else:
            raise Fatal(f"unknown record opcode {opcode:#04x} at offset {pos}: the file is corrupt")

    # -- the data section's records, by `_DATA_RECORDS` ---------------------------------------------

    def _schema_record(self, pos: int, end: int, body: memoryview) -> None:
        self._schema(self._read(rec.Schema, pos, body), pos)

    def _channel_record(self, pos: int, end: int, body: memoryview) -> None:
        self._channel(self._read(rec.Channel, pos, body), pos)

    def _unchunked_message(self, pos: int, end: int, body: memoryview) -> None:
        self.unchunked_messages += 1
        try:
            self._message(pos, body)
        except _DecodeFailure as exc:
            raise Fatal(str(exc)) from None

    def _message_index_record(self, pos: int, end: int, body: memoryview) -> None:
        self._message_index(self._read(rec.MessageIndex, pos, body), pos, end)

    def _metadata_record(self, pos: int, end: int, body: memoryview) -> None:
        self.metadata.append((pos, end - pos, self._read(rec.Metadata, pos, body)))

    def _attachment_record(self, pos: int, end: int, body: memoryview) -> None:
        attachment = self._read(rec.Attachment, pos, body)
        crc_at = len(_serialized_body(attachment)) - 4  # the record may be padded
        (crc,) = struct.unpack_from("<I", body, crc_at)
        if crc == 0:
            self.problem(f"attachment {attachment.name!r} at offset {pos} has no CRC")
        elif zlib.crc32(body[:crc_at]) != crc:
            self.problem(f"attachment {attachment.name!r} at offset {pos} fails its CRC check: the file is corrupt")
        self.attachments.append((pos, end - pos, attachment))

    def _data_end_record(self, pos: int, end: int, body: memoryview) -> None:
        data_end = self._read(rec.DataEnd, pos, body)
        if data_end.data_section_crc and zlib.crc32(self.view[:pos]) != data_end.data_section_crc:
            self.problem("the data section fails its CRC check: the file is corrupt")
        self.data_end = end

    def _schema(self, schema: rec.Schema, pos: int) -> None:
        known = self.schemas.setdefault(schema.id, schema)
        if known != schema:
            self.problem(f"schema id {schema.id} is defined twice, differently (second at offset {pos})")

    def _channel(self, channel: rec.Channel, pos: int) -> None:
        known = self.channels.setdefault(channel.id, channel)
        if known != channel:
            self.problem(f"channel id {channel.id} is defined twice, differently (second at offset {pos})")
            return
        if channel.id in self.states:
            return
        schema = self.schemas.get(channel.schema_id)
        self.states[channel.id] = ChannelState(channel.topic, self.decodable(channel, schema))

    def _message(self, pos: int, body: memoryview, chunk: Chunk | None = None) -> None:
        if len(body) < MESSAGE_HEADER.size:
            raise _DecodeFailure(f"message record at offset {pos} is too short")
        channel_id, sequence, log_time, publish_time = MESSAGE_HEADER.unpack_from(body)
        if chunk is not None:
            chunk.entries.setdefault(channel_id, []).append((log_time, pos))
        state = self.states.get(channel_id)
        if state is None:
            self.tally.add("messages on an undefined channel", f"channel id {channel_id}")
            return
        topic = state.topic
        if log_time < state.last_time:
            self.tally.add(f"{topic}: log time goes backwards", f"{state.last_time} then {log_time}")
        if sequence != state.count and not self.damaged:  # after a lost chunk, counts run behind
            self.tally.add(f"{topic}: sequence numbers are not 0, 1, 2, …", f"message {state.count} has {sequence}")
        if publish_time != log_time:
            self.tally.add(f"{topic}: publish time differs from log time", f"at log time {log_time}")
        state.count += 1
        state.last_time = log_time
        if self.min_time is None or log_time < self.min_time:
            self.min_time = log_time
        if self.max_time is None or log_time > self.max_time:
            self.max_time = log_time
        if state.decodable and not state.too_long:
            payload = bytes(body[MESSAGE_HEADER.size:])
            if len(payload) > state.bound:
                state.too_long, state.payloads, state.times = len(payload), [], []
            else:
                state.payloads.append(payload)
                state.times.append(log_time)

    def _chunk(self, pos: int, end: int, body: memoryview) -> None:
        try:
            start_ns, end_ns, usize, crc, clen = CHUNK_HEADER.unpack_from(body)
            compression = bytes(body[CHUNK_HEADER.size : CHUNK_HEADER.size + clen]).decode()
            (dlen,) = struct.unpack_from("<Q", body, CHUNK_HEADER.size + clen)
        except (struct.error, UnicodeDecodeError) as exc:
            raise Fatal(f"malformed chunk record at offset {pos} ({exc})") from None
        start = CHUNK_HEADER.size + clen + 8
        if start + dlen > len(body):
            raise Fatal(f"malformed chunk record at offset {pos} (its data overruns the record)")
        compressed = body[start : start + dlen]
        chunk = Chunk(pos, end - pos, start_ns, end_ns, usize, compression, dlen)
        self.chunks.append(chunk)
        self.last_chunk = chunk
        where = f"chunk at offset {pos}"
        try:
            raw = decompress(where, compression, compressed, usize)
        except UnreadableChunk as exc:
            self.problem(str(exc))
            self.damaged = True
            return
        if crc == 0:
            self.problem(f"{where} has no CRC")
        elif zlib.crc32(raw) != crc:
            self.problem(f"{where} fails its CRC check (stored {crc:#010x}, computed {zlib.crc32(raw):#010x}): "
                         "the file is corrupt")
            self.damaged = True
            return
        try:
            self._chunk_records(chunk, raw)
        except _DecodeFailure as exc:
            self.problem(f"{where}: {exc}")
            self.damaged = True
            return
        chunk.readable = True
        times = [t for entries in chunk.entries.values() for t, _ in entries]
        if times:
            chunk.message_times = (min(times), max(times))
            if chunk.message_times != (start_ns, end_ns):
                self.problem(f"{where} says its messages span {start_ns}..{end_ns} ns, they span "
                             f"{chunk.message_times[0]}..{chunk.message_times[1]} ns")

    def _chunk_records(self, chunk: Chunk, raw: bytes) -> None:
        view = memoryview(raw)
        try:
            for opcode, pos, end in chunk_records(raw):
                body = view[pos + RECORD_HEADER.size : end]
                if opcode == Opcode.MESSAGE:
                    self._message(pos, body, chunk)
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    try:
                        if opcode == Opcode.SCHEMA:
                            self._schema(self._read(rec.Schema, pos, body, "chunk offset"), pos)
                        else:
                            self._channel(self._read(rec.Channel, pos, body, "chunk offset"), pos)
                    except Fatal as exc:
                        raise _DecodeFailure(str(exc)) from None
                else:
                    raise _DecodeFailure(f"a {opcode_name(opcode)} record at chunk offset {pos} (chunks hold only "
                                         "schemas, channels and messages)")
        except ValueError as exc:
            raise _DecodeFailure(str(exc)) from None

    def _message_index(self, index: rec.MessageIndex, pos: int, end: int) -> None:
        chunk = self.last_chunk
        if chunk is None:
            self.problem(f"message index at offset {pos} does not follow a chunk")
            return
        if index.channel_id in chunk.index_offsets:
            self.problem(f"chunk at offset {chunk.offset} has two message indexes for channel {index.channel_id}")
        chunk.index_offsets[index.channel_id] = pos
        chunk.index_end = end
        if chunk.readable and chunk.entries.get(index.channel_id, []) != index.records:
            self.problem(f"the message index at offset {pos} (channel {index.channel_id}) does not match the "
                         f"messages of the chunk at offset {chunk.offset}: the file is corrupt")

    def _summary_record(self, opcode: int, pos: int, end: int, body: memoryview) -> None:
        if opcode not in _SUMMARY_RECORDS:
            raise Fatal(f"a {opcode_name(opcode)} record in the summary section at offset {pos}")
        self.summary.append((pos, end, opcode, self._read(_SUMMARY_RECORDS[opcode], pos, body)))

    def _footer(self, footer: rec.Footer, pos: int) -> None:
        self.footer = footer
        if self.data_end is None:
            raise Fatal(f"footer at offset {pos} without a data end record before it")
        if self.summary_trusted is None:  # the footer is not where the preload looked for it
            self._check_summary_crc(footer, pos)

    def _check_summary_crc(self, footer: rec.Footer, pos: int) -> None:
        """The footer's CRC covers the summary section and the footer's own first two fields."""
        start = footer.summary_start or pos
        self.summary_trusted = not footer.summary_crc or (
            len(MAGIC) < start <= pos and zlib.crc32(self.view[start : pos + 25]) == footer.summary_crc
        )
        if not self.summary_trusted:
            self.problem("the summary section fails its CRC check: the file is corrupt")

    def _preload_definitions(self) -> None:
        """Take the schemas and channels from an intact summary before the scan.

        Then messages can be checked even when the chunk that defined their channel is damaged, and
        a channel without messages (which may be only in the summary) is known.
        """
        data, pos = self.data, len(self.data) - len(MAGIC) - _FOOTER_RECORD_LENGTH
        if pos < len(MAGIC) or not data.endswith(MAGIC) or data[pos : pos + 9] != _FOOTER_PREFIX:
            return
        footer = rec.Footer(*struct.unpack_from("<QQI", data, pos + 9))
        self._check_summary_crc(footer, pos)
        if not self.summary_trusted or footer.summary_start < len(MAGIC):
            return
        at = footer.summary_start
        while at + 9 <= pos:
            opcode = data[at]
            (length,) = struct.unpack_from("<Q", data, at + 1)
            end = at + 9 + length
            if end > pos:
                return
            try:
                if opcode == Opcode.SCHEMA:
                    self._schema(self._read(rec.Schema, at, self.view[at + 9 : end]), at)
                elif opcode == Opcode.CHANNEL:
                    self._channel(self._read(rec.Channel, at, self.view[at + 9 : end]), at)
            except Fatal:
                return  # the scan will say what is wrong
            at = end

"""The fast chunk reader gives exactly what the mcap library gives, and refuses damaged chunks."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from qrkit.log.chunks import channel_payloads
from qrkit.log.reader import LogError, read_episode

SAMPLE = sorted((Path(__file__).resolve().parents[1] / "datasets" / "sample-small" / "data").glob("*.mcap"))


def library_payloads(data: bytes, start_ns=None, end_ns=None) -> dict[int, list[bytes]]:
    payloads: dict[int, list[bytes]] = {}
    reader = make_reader(io.BytesIO(data))
    for _, channel, message in reader.iter_messages(starting_at=start_ns, ending_before=end_ns, log_time_order=False):
        payloads.setdefault(channel.id, []).append(message.data)
    return payloads


def fast_payloads(data: bytes, start_ns=None, end_ns=None) -> dict[int, list[bytes]]:
    summary = make_reader(io.BytesIO(data)).get_summary()
    found = channel_payloads(data, summary.chunk_indexes, set(summary.channels), start_ns, end_ns)
    return {channel: items for channel, items in found.items() if items}


@pytest.mark.parametrize("path", SAMPLE[:2], ids=lambda p: p.name)
@pytest.mark.parametrize("window", [(None, None), (0, 1), (2_000_000_000, 7_500_000_000), (10**12, None)])
def test_every_channel_and_time_window_matches_the_mcap_library(path, window):
    data = path.read_bytes()
    assert fast_payloads(data, *window) == library_payloads(data, *window)


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.LZ4, CompressionType.ZSTD])
def test_small_chunks_of_every_compression(compression):
    stream = io.BytesIO()
    writer = Writer(stream, compression=compression, chunk_size=200)
    writer.start(profile="", library="test")
    schema = writer.register_schema(name="x", encoding="", data=b"")
    channels = [writer.register_channel(topic=f"/t{i}", message_encoding="raw", schema_id=schema) for i in range(3)]
    for k in range(120):
        writer.add_message(channels[k % 3], log_time=k, publish_time=k, data=bytes([k]) * (k % 17))
    writer.finish()
    data = stream.getvalue()
    assert len(make_reader(io.BytesIO(data)).get_summary().chunk_indexes) > 5
    assert fast_payloads(data) == library_payloads(data)
    assert fast_payloads(data, 30, 60) == library_payloads(data, 30, 60)


def test_a_flipped_byte_in_a_chunk_is_a_clear_error(tmp_path):
    data = bytearray(SAMPLE[0].read_bytes())
    index = make_reader(io.BytesIO(bytes(data))).get_summary().chunk_indexes[0]
    data[index.chunk_start_offset + index.chunk_length - 100] ^= 0xFF  # inside the compressed records
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with pytest.raises(LogError, match="not a readable qrkit episode"):
        read_episode(damaged)


def test_the_reader_still_reads_files_without_chunks(tmp_path):
    data = SAMPLE[0].read_bytes()
    whole = read_episode(SAMPLE[0])
    stream = io.BytesIO()
    writer = Writer(stream, use_chunking=False)  # messages in the data section: the mcap library's path
    writer.start(profile="ros2", library="test")
    source = make_reader(io.BytesIO(data))
    ids = {}
    for schema, channel, message in source.iter_messages(log_time_order=False):
        if channel.id not in ids:
            schema_id = writer.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data)
            ids[channel.id] = writer.register_channel(topic=channel.topic, message_encoding=channel.message_encoding,
                                                      schema_id=schema_id)
        writer.add_message(ids[channel.id], log_time=message.log_time, publish_time=message.publish_time,
                           data=message.data, sequence=message.sequence)
    for metadata in source.iter_metadata():
        writer.add_metadata(metadata.name, metadata.metadata)
    for attachment in source.iter_attachments():
        writer.add_attachment(attachment.log_time, attachment.create_time, attachment.name, attachment.media_type,
                              attachment.data)
    writer.finish()
    assert not make_reader(io.BytesIO(stream.getvalue())).get_summary().chunk_indexes
    copy = tmp_path / "copy.mcap"
    copy.write_bytes(stream.getvalue())
    again = read_episode(copy)
    assert (again.actions == whole.actions).all() and (again.scans == whole.scans).all()

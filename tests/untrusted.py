"""Hostile episode files and every reader they reach: shared by tests/test_untrusted.py and the
atheris target tests/fuzz_readers.py.

`mutations` makes a seeded corpus from one good episode:
* rewritten files, whose every CRC, size, index and offset is right (the mcap writer makes them),
  with damaged contents: flipped, cut or grown message payloads, a config or world that is not
  one, a metadata value that is not a number;
* raw edits of the bytes: truncations, flipped bytes, and huge or zero values written over the
  length fields of records and over a chunk's sizes (2**63 and such), with the chunk's CRC fixed
  up where the edit is inside the chunk's records, so that the edit reaches the parsers.

`read_everywhere` hands one file to every entry point that reads an episode: `read_episode` (every
topic, the training topics, a time window), `qrkit info`'s `inspect_episode`, and as the only
episode of a dataset whose row matches it: `inspect_dataset`, `open_dataset` + `Dataset.read`,
the replay prefill of `train --dataset`, and `verify_episode` where the file reads. The only
exception it lets out is the one-line `QrkitError`; anything else is a bug in a reader.
"""

from __future__ import annotations

import hashlib
import io
import json
import random
import struct
import zlib
from pathlib import Path

import zstandard
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from qrkit.agents.agent import build_replay
from qrkit.agents.config import AgentConfig
from qrkit.config import SimConfig
from qrkit.errors import QrkitError
from qrkit.log import dataset as ds
from qrkit.log.chunks import CHUNK_HEADER, RECORD_HEADER
from qrkit.log.reader import TRANSITION_TOPICS, read_episode
from qrkit.log.validate import inspect_dataset, inspect_episode
from qrkit.log.verify import VERIFIED_TOPICS, verify_episode
from qrkit.train.prefill import prefill

SAMPLE = Path(__file__).resolve().parent.parent / "datasets" / "sample-small"
GOOD = SAMPLE / "data" / "episode_000000.mcap"
HUGE = (2**63 - 1, 2**63, 2**64 - 1, 2**32, 0, 1)


def mutations(seed: int, count: int) -> list[tuple[str, bytes]]:
    """`count` hostile variants of the sample episode, the same for the same seed."""
    rng = random.Random(seed)
    good = GOOD.read_bytes()
    makers = [_payload_edit, _context_edit, _truncate, _flip, _size_field, _chunk_field, _chunk_records_edit]
    corpus = []
    for k in range(count):
        maker = makers[k % len(makers)]
        name, data = maker(good, rng)
        corpus.append((f"{k:04d}-{maker.__name__.lstrip('_')}-{name}", data))
    return corpus


# ---- files rewritten whole: every checksum right, the contents damaged ------------------------------

def _rewrite(good: bytes, edit_message=None, edit_metadata=None, edit_attachment=None) -> bytes:
    reader = make_reader(io.BytesIO(good))
    stream = io.BytesIO()
    writer = Writer(stream, compression=CompressionType.ZSTD)
    header = reader.get_header()
    writer.start(profile=header.profile, library=header.library)
    summary = reader.get_summary()
    schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
    channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata)
                   for cid, c in summary.channels.items()}
    for _, channel, message in reader.iter_messages(log_time_order=False):
        data = message.data if edit_message is None else edit_message(channel.topic, message.data)
        if data is not None:
            writer.add_message(channel_ids[channel.id], message.log_time, data, message.publish_time, message.sequence)
    for attachment in reader.iter_attachments():
        data = attachment.data if edit_attachment is None else edit_attachment(attachment.data)
        writer.add_attachment(attachment.create_time, attachment.log_time, attachment.name, attachment.media_type, data)
    for metadata in reader.iter_metadata():
        values = dict(metadata.metadata)
        writer.add_metadata(metadata.name, values if edit_metadata is None else edit_metadata(values))
    writer.finish()
    return stream.getvalue()


def _payload_edit(good: bytes, rng: random.Random) -> tuple[str, bytes]:
    topic = rng.choice(["/camera/image", "/scan", "/odom", "/tf", "/cmd_vel", "/qrkit/step", "/tf_static",
                        "/camera/camera_info", "/world"])
    kind = rng.choice(["flip", "cut", "grow", "drop", "nan"])
    victim = rng.randrange(1, 12)
    seen = {"n": 0}

    def edit(name: str, data: bytes) -> bytes | None:
        if name != topic:
            return data
        seen["n"] += 1
        if seen["n"] != victim and kind != "nan":
            return data
        payload = bytearray(data)
        if kind == "flip":
            for _ in range(rng.randrange(1, 8)):
                payload[rng.randrange(len(payload))] ^= 1 << rng.randrange(8)
        elif kind == "cut":
            del payload[rng.randrange(len(payload)):]
        elif kind == "grow":
            payload += bytes(rng.randrange(1, 64))
        elif kind == "drop":
            return None
        elif kind == "nan" and len(payload) > 16:  # a float64/float32 NaN somewhere past the header
            at = rng.randrange(8, len(payload) - 8)
            payload[at:at + 8] = struct.pack("<d", float("nan"))
        return bytes(payload)

    return f"{topic.strip('/').replace('/', '_')}-{kind}", _rewrite(good, edit_message=edit)


def _context_edit(good: bytes, rng: random.Random) -> tuple[str, bytes]:
    kind = rng.choice(["config", "episode", "seed", "world-key", "world-nan", "world-shape", "world-json",
                       "config-deep", "config-huge"])

    def metadata(values: dict) -> dict:
        if kind == "config":
            config = json.loads(values["config"])
            config["lidar"]["beams"] = rng.choice([0, -3, 7, 10**9])
            return {**values, "config": json.dumps(config)}
        if kind == "config-deep":
            return {**values, "config": "[" * 100_000 + "]" * 100_000}
        if kind == "config-huge":
            config = json.loads(values["config"])
            config["world"]["num_obstacles"] = int("9" * 400)
            return {**values, "config": json.dumps(config)}
        if kind == "episode":
            return {**values, "episode": rng.choice(["-1", "x", "", "1e9"])}
        if kind == "seed":
            return {k: v for k, v in values.items() if k != "episode_seed"}
        return values

    def attachment(data: bytes) -> bytes:
        world = json.loads(data)
        if kind == "world-key":
            world.pop(rng.choice(sorted(world)))
        elif kind == "world-nan":
            world["size"] = float("nan")
        elif kind == "world-shape":
            world["goal"] = [1.0, 2.0, 3.0]
        elif kind == "world-json":
            return b"{not json"
        return json.dumps(world).encode()

    return kind, _rewrite(good, edit_metadata=metadata, edit_attachment=attachment)


# ---- raw edits of the bytes -------------------------------------------------------------------------

def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of each top-level record."""
    found, pos = [], 8
    while pos + 9 <= len(data):
        opcode, length = RECORD_HEADER.unpack_from(data, pos)
        found.append((pos, opcode, length))
        if opcode == 0x02:  # footer
            break
        pos += 9 + length
    return found


def _truncate(good: bytes, rng: random.Random) -> tuple[str, bytes]:
    at = rng.randrange(len(good))
    return f"at-{at}", good[:at]


def _flip(good: bytes, rng: random.Random) -> tuple[str, bytes]:
    data = bytearray(good)
    for _ in range(rng.randrange(1, 16)):
        data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    return "bytes", bytes(data)


def _size_field(good: bytes, rng: random.Random) -> tuple[str, bytes]:
    """A record's length prefix set to a huge, zero or off-by-some value."""
    offset, opcode, length = rng.choice(_records(good))
    value = rng.choice(HUGE + (length + rng.randrange(-9, 10),)) % 2**64
    data = bytearray(good)
    struct.pack_into("<Q", data, offset + 1, value)
    return f"opcode-{opcode:#04x}-{value}", bytes(data)


def _chunk_field(good: bytes, rng: random.Random) -> tuple[str, bytes]:
    """A chunk's uncompressed size, compression name length or data length set to a hostile value."""
    chunks = [offset for offset, opcode, _ in _records(good) if opcode == 0x06]
    offset = rng.choice(chunks) + 9
    field, form = rng.choice([(16, "<Q"), (28, "<I"), (None, "<Q")])
    if field is None:  # the data length, after the compression name
        (name_length,) = struct.unpack_from("<I", good, offset + 28)
        field = CHUNK_HEADER.size + name_length
    value = rng.choice(HUGE) % (2**64 if form == "<Q" else 2**32)
    data = bytearray(good)
    struct.pack_into(form, data, offset + field, value)
    return f"at-{field}-{value}", bytes(data)


def _chunk_records_edit(good: bytes, rng: random.Random) -> tuple[str, bytes]:
    """Inside a chunk's records: a length or byte changed, then recompressed at the same size and with its
    CRC fixed up, so that only the record walk can tell."""
    chunks = [(offset, length) for offset, opcode, length in _records(good) if opcode == 0x06]
    offset, length = rng.choice(chunks)
    body = offset + 9
    start, end, usize, _, name_length = CHUNK_HEADER.unpack_from(good, body)
    data_at = body + CHUNK_HEADER.size + name_length + 8
    (data_length,) = struct.unpack_from("<Q", good, data_at - 8)
    records = bytearray(zstandard.ZstdDecompressor().decompress(good[data_at:data_at + data_length],
                                                                max_output_size=usize))
    inner, pos = [], 0
    while pos + 9 <= len(records):
        _, record_length = RECORD_HEADER.unpack_from(records, pos)
        inner.append(pos)
        pos += 9 + record_length
    at = rng.choice(inner)
    kind = rng.choice(["length", "opcode", "header"])
    if kind == "length":
        struct.pack_into("<Q", records, at + 1, rng.choice(HUGE + (rng.randrange(0, 40),)) % 2**64)
    elif kind == "opcode":
        records[at] = rng.choice([0x00, 0x01, 0x06, 0x7F, 0xFF])
    else:
        records[at + 9 + rng.randrange(0, 22)] ^= 0xFF  # the message header: channel, sequence, times
    packed = zstandard.ZstdCompressor().compress(bytes(records))
    header = CHUNK_HEADER.pack(start, end, usize, zlib.crc32(records), name_length)
    name = good[body + CHUNK_HEADER.size:body + CHUNK_HEADER.size + name_length]
    chunk = header + name + struct.pack("<Q", len(packed)) + packed
    rebuilt = good[:offset] + RECORD_HEADER.pack(0x06, len(chunk)) + chunk + good[body + length:]
    return kind, rebuilt


# ---- every reader -----------------------------------------------------------------------------------

def read_everywhere(data: bytes, folder: Path) -> list[str]:
    """Hand `data` to every reader (see the module docstring); returns the one-line errors they gave.

    Raises whatever else a reader raised: that is the bug to find."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "episode.mcap"
    path.write_bytes(data)
    errors: list[str] = []
    log = _attempt(errors, lambda: read_episode(path))
    _attempt(errors, lambda: read_episode(path, TRANSITION_TOPICS))
    _attempt(errors, lambda: read_episode(path, start_ns=500_000_000, end_ns=3_000_000_000))
    if log is not None:  # what the reader promises of what it accepts
        assert len({len(log.steps), len(log.frames), len(log.scans), len(log.poses)}) == 1
        assert ((log.actions[1:] >= 0) & (log.actions[1:] < len(log.config.robot.actions))).all()
    inspect_episode(path)
    root = _dataset_of(folder / "dataset", data)
    inspect_dataset(root)
    dataset = _attempt(errors, lambda: ds.open_dataset(root))
    if dataset is not None:
        _attempt(errors, lambda: dataset.read(dataset.rows[0], VERIFIED_TOPICS))
    config = SimConfig.from_dict(json.loads((SAMPLE / "meta" / "info.json").read_text())["config"])
    replay = build_replay(AgentConfig(observation="camera+lidar", replay_size=1000), config, seed=0)
    _attempt(errors, lambda: prefill(replay, [root], config))
    if log is not None and len(log.steps) <= 200:
        _attempt(errors, lambda: verify_episode(read_episode(path, VERIFIED_TOPICS)))
    return errors


def _attempt(errors: list[str], action):
    try:
        return action()
    except QrkitError as exc:
        text = str(exc)
        assert "\n" not in text.strip(), f"a multi-line error: {text!r}"
        errors.append(text)
        return None


def _dataset_of(root: Path, data: bytes) -> Path:
    """A dataset whose one row describes `data` exactly (so that only the file's contents are wrong)."""
    (root / "data").mkdir(parents=True, exist_ok=True)
    (root / "meta").mkdir(exist_ok=True)
    info = json.loads((SAMPLE / "meta" / "info.json").read_text())
    good_row = json.loads((SAMPLE / "meta" / "episodes.jsonl").read_text().splitlines()[0])
    row = {**good_row, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    info["totals"] = {**info["totals"], "episodes": 1}
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "meta" / "episodes.jsonl").write_text(json.dumps(row) + "\n")
    (root / "data" / "episode_000000.mcap").write_bytes(data)
    return root

"""qrkit.log.validate: good datasets and episodes pass with the right counts; damaged ones are named."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import zstandard
from mcap.reader import make_reader
from mcap.records import Message
from mcap.writer import CompressionType, IndexType, Writer

from qrkit.config import preset
from qrkit.log import messages as msg
from qrkit.log.dataset import EPISODES, INFO, episode_file, read_rows
from qrkit.log.validate import (
    DatasetReport,
    EpisodeReport,
    inspect_dataset,
    inspect_episode,
    inspect_path,
)
from qrkit.rollout.record import record_dataset

EPISODE_COUNT = 3


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("recorded") / "dataset"
    record_dataset(root, preset("small"), episodes=EPISODE_COUNT, seed=0, policy="scripted")
    return root


@pytest.fixture
def dataset(recorded, tmp_path) -> Path:
    """A private copy of the recorded dataset, free to damage."""
    root = tmp_path / "dataset"
    shutil.copytree(recorded, root)
    return root


@pytest.fixture
def episode(dataset) -> Path:
    return dataset / episode_file(0)


def matching(report, path: Path, *words: str) -> list[str]:
    """The problems about `path` ("{path}: …") whose text after the path has every one of `words`."""
    prefix = f"{path}: "
    return [p for p in report.problems if p.startswith(prefix) and all(w in p[len(prefix):] for w in words)]


def assert_problem(report, path: Path, *words: str) -> None:
    assert not report.ok
    assert matching(report, path, *words), f"no problem naming {path} with {words}: {report.problems}"


def chunk_spans(path: Path) -> list[tuple[int, int]]:
    """(start, end) file offsets of each chunk's compressed data."""
    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    return [(c.chunk_start_offset + c.chunk_length - c.compressed_size, c.chunk_start_offset + c.chunk_length)
            for c in summary.chunk_indexes]


def flip_bit(path: Path, offset: int, bit: int = 0) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 1 << bit
    path.write_bytes(bytes(data))


def rewrite(source: Path, target: Path, *, schema_names=None, encodings=None, edit=None, **writer_options) -> None:
    """Copy an episode record by record with the mcap Writer, changing what the arguments say.

    schema_names / encodings: topic → a schema name / message encoding to use instead;
    edit(topic, message) → the Message to write instead (or None to drop it).
    """
    schema_names, encodings = schema_names or {}, encodings or {}
    with source.open("rb") as stream:
        reader = make_reader(stream)
        header, summary = reader.get_header(), reader.get_summary()
        metadata, attachments = list(reader.iter_metadata()), list(reader.iter_attachments())
        messages = [(channel.topic, message) for _, channel, message in reader.iter_messages(log_time_order=False)]
    with target.open("wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD, **writer_options)
        writer.start(profile=header.profile, library=header.library)
        schema_ids = {
            sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in sorted(summary.schemas.items())
        }
        channel_ids = {}
        for _, channel in sorted(summary.channels.items()):
            schema_id = schema_ids[channel.schema_id]
            if channel.topic in schema_names:
                schema = summary.schemas[channel.schema_id]
                schema_id = writer.register_schema(schema_names[channel.topic], schema.encoding, schema.data)
            channel_ids[channel.topic] = writer.register_channel(
                channel.topic, encodings.get(channel.topic, channel.message_encoding), schema_id
            )
        for record in metadata:
            writer.add_metadata(record.name, record.metadata)
        for attachment in attachments:
            writer.add_attachment(attachment.create_time, attachment.log_time, attachment.name,
                                  attachment.media_type, attachment.data)
        for topic, message in messages:
            if edit is not None:
                message = edit(topic, message)
                if message is None:
                    continue
            writer.add_message(channel_ids[topic], message.log_time, message.data, message.publish_time,
                               message.sequence)
        writer.finish()


# --- good input -----------------------------------------------------------------------------------


def test_a_recorded_dataset_has_no_problems_and_the_rows_counts(dataset):
    rows = read_rows(dataset)
    report = inspect_dataset(dataset)
    assert report.problems == []
    assert report.ok
    assert report.episodes == len(rows) == EPISODE_COUNT
    assert report.steps == sum(row["steps"] for row in rows)
    assert report.bytes == sum(row["bytes"] for row in rows)
    assert sum(report.outcomes.values()) == EPISODE_COUNT
    for outcome, count in report.outcomes.items():
        assert count == sum(row["outcome"] == outcome for row in rows)
    assert report.success_rate == pytest.approx(report.outcomes["success"] / EPISODE_COUNT)
    assert [e.path for e in report.episode_reports] == [dataset / row["file"] for row in rows]
    period_ns = round(preset("small").robot.control_period * 1e9)
    for row, episode in zip(rows, report.episode_reports):
        steps = row["steps"]
        assert episode.ok
        assert (episode.episode, episode.episode_seed, episode.steps, episode.outcome) == (
            row["episode"], row["seed"], steps, row["outcome"])
        assert episode.size == row["bytes"]
        counts = {topic: stats.count for topic, stats in episode.topics.items()}
        assert counts == dict.fromkeys(msg.per_step_topics(), steps + 1) | {
            msg.CMD_VEL: steps, msg.TF_STATIC: 4, msg.WORLD: 1}
        assert episode.message_count == sum(counts.values())
        assert (episode.start_ns, episode.end_ns) == (0, steps * period_ns)
    total = sum(row["steps"] for row in rows)
    assert {t: s.count for t, s in report.topics.items()} == dict.fromkeys(
        msg.per_step_topics(), total + EPISODE_COUNT) | {
        msg.CMD_VEL: total, msg.TF_STATIC: 4 * EPISODE_COUNT, msg.WORLD: EPISODE_COUNT}


def test_a_recorded_episode_file_has_no_problems(episode):
    report = inspect_episode(episode)
    assert report.problems == []
    assert report.path == episode and report.size == episode.stat().st_size
    assert report.profile == "ros2" and report.library.startswith("qrkit ")
    assert report.chunk_count >= 1
    assert {t: s.type for t, s in report.topics.items()} == msg.TOPIC_TYPES
    assert {s.message_encoding for s in report.topics.values()} == {"cdr"}
    assert report.metadata["episode"] == "0"


def test_inspect_path_picks_the_report(dataset, episode):
    assert isinstance(inspect_path(dataset), DatasetReport)
    assert isinstance(inspect_path(str(episode)), EpisodeReport)


def test_reports_are_json(dataset, episode):
    (dataset / "data" / "stray.txt").write_text("x")
    episode.write_bytes(episode.read_bytes()[:1000])
    for report in (inspect_dataset(dataset), inspect_episode(episode)):
        data = json.loads(json.dumps(report.to_dict()))
        assert data["ok"] is False and data["problems"] == report.problems
    data = json.loads(json.dumps(inspect_dataset(dataset).to_dict()))
    assert data["episodes"] == EPISODE_COUNT and len(data["episode_reports"]) == EPISODE_COUNT


def test_an_unchanged_rewrite_passes(episode, tmp_path):
    """The rewriting helper the tests below use changes nothing by itself."""
    copy = tmp_path / "copy.mcap"
    rewrite(episode, copy)
    assert inspect_episode(copy).problems == []


# --- damaged episode files ------------------------------------------------------------------------


def test_a_truncated_file(dataset, episode):
    data = episode.read_bytes()
    episode.write_bytes(data[: len(data) // 2])
    assert_problem(inspect_episode(episode), episode, "truncated")
    assert_problem(inspect_dataset(dataset), episode, "truncated")


def test_a_file_cut_anywhere_gives_a_problem_and_never_raises(episode, tmp_path):
    data = episode.read_bytes()
    cut = tmp_path / "cut.mcap"
    for size in [1, 8, 9, 30, 100, 1000, len(data) // 3, len(data) - 40, len(data) - 9, len(data) - 8, len(data) - 1]:
        cut.write_bytes(data[:size])
        assert not inspect_episode(cut).ok, size


def test_a_flipped_bit_in_the_middle_of_a_chunk(dataset, episode):
    start, end = chunk_spans(episode)[0]
    flip_bit(episode, (start + end) // 2, 3)
    assert_problem(inspect_episode(episode), episode, "chunk")
    assert_problem(inspect_dataset(dataset), episode, "sha256")


def test_flipped_bits_across_every_chunk(episode, tmp_path):
    """Each flip is caught, or leaves the chunk's contents the same bytes (zstd has a little slack)."""
    original = episode.read_bytes()
    damaged, same = tmp_path / "flipped.mcap", 0
    for start, end in chunk_spans(episode):
        reference = zstandard.decompress(original[start:end])
        for offset in range(start, end, max(1, (end - start) // 40)):
            data = bytearray(original)
            data[offset] ^= 1 << (offset % 8)
            damaged.write_bytes(bytes(data))
            if inspect_episode(damaged).ok:
                assert zstandard.decompress(bytes(data[start:end])) == reference, offset
                same += 1
    assert same <= 4


def test_a_flipped_bit_in_the_summary(episode):
    data = episode.read_bytes()
    footer = len(data) - 8 - 29  # the footer record: opcode, length, summary_start, …
    summary_start = int.from_bytes(data[footer + 9 : footer + 17], "little")
    assert chunk_spans(episode)[-1][1] < summary_start < footer
    flip_bit(episode, (summary_start + footer) // 2)
    assert_problem(inspect_episode(episode), episode, "summary", "CRC")


def test_not_an_mcap_file(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("these are not the bytes you are looking for\n")
    assert_problem(inspect_episode(path), path, "not an MCAP file")


def test_an_empty_file(tmp_path):
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    report = inspect_episode(path)
    assert_problem(report, path, "empty")
    assert report.size == 0


def test_a_file_that_does_not_exist(tmp_path):
    path = tmp_path / "nothing.mcap"
    report = inspect_episode(path)
    assert_problem(report, path, "cannot read")
    assert report.size is None


def test_a_foreign_schema(episode, tmp_path):
    path = tmp_path / "foreign.mcap"
    rewrite(episode, path, schema_names={msg.SCAN: "foo_msgs/msg/Bar"})
    report = inspect_episode(path)
    assert_problem(report, path, msg.SCAN, "foo_msgs/msg/Bar")
    assert len(report.problems) == 1, report.problems
    assert report.topics[msg.SCAN].type == "foo_msgs/msg/Bar"


def test_a_small_foreign_mcap(tmp_path):
    """Written from scratch: profile ros2, one /scan channel with a foreign schema, nothing of qrkit's."""
    path = tmp_path / "foreign.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="someone else")
        schema = writer.register_schema("foo_msgs/msg/Bar", "ros2msg", b"int32 x\n")
        channel = writer.register_channel(msg.SCAN, "cdr", schema)
        for k in range(3):
            writer.add_message(channel, log_time=k, publish_time=k, data=b"\x00\x01\x00\x00" + bytes(4))
        writer.finish()
    report = inspect_episode(path)
    assert_problem(report, path, msg.SCAN, "foo_msgs/msg/Bar")
    assert_problem(report, path, "no /camera/image channel")
    assert_problem(report, path, "'qrkit' metadata")
    assert_problem(report, path, "world.json")
    assert report.topics == {msg.SCAN: report.topics[msg.SCAN]} and report.topics[msg.SCAN].count == 3


def test_an_unknown_topic(episode, tmp_path):
    path = tmp_path / "unknown.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="someone else")
        writer.register_channel("/chatter", "cdr", writer.register_schema("std_msgs/msg/String", "ros2msg", b""))
        writer.finish()
    assert_problem(inspect_episode(path), path, "unknown topic '/chatter'")


def test_a_channel_that_is_not_cdr(episode, tmp_path):
    path = tmp_path / "json.mcap"
    rewrite(episode, path, encodings={msg.SCAN: "json"})
    report = inspect_episode(path)
    assert_problem(report, path, msg.SCAN, "'json'")
    assert len(report.problems) == 1, report.problems
    assert report.topics[msg.SCAN].message_encoding == "json"


def test_a_file_without_a_summary(episode, tmp_path):
    path = tmp_path / "no-summary.mcap"
    rewrite(episode, path, repeat_schemas=False, repeat_channels=False, use_statistics=False,
            use_summary_offsets=False, index_types=IndexType.NONE)
    report = inspect_episode(path)
    assert_problem(report, path, "no summary")
    assert len(report.problems) == 1, report.problems


def test_a_summary_without_statistics(episode, tmp_path):
    path = tmp_path / "no-statistics.mcap"
    rewrite(episode, path, use_statistics=False)
    report = inspect_episode(path)
    assert_problem(report, path, "no statistics")
    assert len(report.problems) == 1, report.problems


def test_a_message_that_does_not_decode(episode, tmp_path):
    path = tmp_path / "bad-message.mcap"

    def cut_one_scan(topic: str, message: Message) -> Message:
        if topic == msg.SCAN and message.sequence == 5:
            message.data = message.data[:40]
        return message

    rewrite(episode, path, edit=cut_one_scan)
    assert_problem(inspect_episode(path), path, msg.SCAN, "1 of", "do not decode")


def test_log_times_that_go_backwards(episode, tmp_path):
    path = tmp_path / "reordered.mcap"

    def move_back(topic: str, message: Message) -> Message:
        if topic == msg.ODOM and message.sequence == 3:
            message.log_time = message.publish_time = 0
        return message

    rewrite(episode, path, edit=move_back)
    assert_problem(inspect_episode(path), path, msg.ODOM, "backwards")


def test_a_missing_step_message(episode, tmp_path):
    path = tmp_path / "short.mcap"
    rewrite(episode, path, edit=lambda topic, m: None if topic == msg.IMAGE and m.sequence == 7 else m)
    report = inspect_episode(path)
    assert_problem(report, path, msg.IMAGE, "messages, expected")


# --- damaged datasets -----------------------------------------------------------------------------


def test_a_missing_episode_file(dataset):
    missing = dataset / episode_file(1)
    missing.unlink()
    report = inspect_dataset(dataset)
    assert_problem(report, missing, "missing")
    assert len(report.problems) == 1, report.problems
    assert report.episodes == EPISODE_COUNT  # totals come from the rows
    assert [r.ok for r in report.episode_reports] == [True, False, True]


def test_a_file_whose_sha256_does_not_match(dataset):
    target = dataset / episode_file(0)
    shutil.copyfile(dataset / episode_file(1), target)  # a valid episode, just not this row's
    assert inspect_episode(target).ok
    report = inspect_dataset(dataset)
    assert_problem(report, target, "sha256")
    assert_problem(report, target, "episode 1", "says 0")


def change_a_version_digit(path: Path) -> None:
    """Change the first digit of the mcap version in the metadata record: same size, still parses."""
    data = bytearray(path.read_bytes())
    data[data.index(b"mcap_version") + len("mcap_version") + 4] ^= 1
    path.write_bytes(bytes(data))


def test_a_changed_metadata_byte_fails_the_data_crc(dataset, tmp_path):
    """qrkit writes a data-section CRC: a changed value in the metadata is seen in the file itself."""
    target = dataset / episode_file(2)
    change_a_version_digit(target)
    episode = inspect_episode(target)
    assert_problem(episode, target, "data section", "CRC")
    assert len(episode.problems) == 1, episode.problems
    report = inspect_dataset(dataset)
    assert_problem(report, target, "data section", "CRC")
    assert_problem(report, target, "sha256", "does not match")
    assert len(report.problems) == 2, report.problems
    assert [r.ok for r in report.episode_reports] == [True, True, False]
    # Without a data-section CRC (the mcap Writer's default) the same change goes unseen: only a row's sha256 sees it.
    plain = tmp_path / "plain.mcap"
    rewrite(dataset / episode_file(1), plain)
    change_a_version_digit(plain)
    assert inspect_episode(plain).ok


def test_files_a_stopped_recording_leaves_are_notes_not_problems(dataset):
    """What a kill leaves (an episode in flight, a gap where a later episode finished first, a finished
    file not yet listed) and a user's own files keep the dataset valid, each said in a note."""
    data, index = dataset / "data", dataset / "meta/episodes.jsonl"
    (data / "notes.txt").write_text("hello")
    (data / "episode_000004.mcap.partial").write_bytes(b"")
    lines = index.read_text().splitlines(keepends=True)
    index.write_text("".join(lines[:1] + lines[2:]))  # episode 1 lost, later ones listed
    unlisted = data / "episode_000001.mcap"
    info = json.loads((dataset / INFO).read_text())
    rows = [json.loads(line) for line in lines[:1] + lines[2:]]
    info["totals"] = {**info["totals"], "episodes": len(rows), "steps": sum(r["steps"] for r in rows),
                      "bytes": sum(r["bytes"] for r in rows)}
    info["totals"]["outcomes"] = {name: sum(r["outcome"] == name for r in rows) for name in info["totals"]["outcomes"]}
    info["totals"]["success_rate"] = info["totals"]["outcomes"]["success"] / len(rows)
    (dataset / INFO).write_text(json.dumps(info))
    report = inspect_dataset(dataset)
    assert report.ok, report.problems
    text = "\n".join(report.notes)
    assert "1 episode(s) in flight were lost when a recording stopped (episode 4)" in text and "--resume" in text
    assert f"{unlisted.name} finished but not listed" in text
    assert "notes.txt not part of the dataset (left alone)" in text
    unlisted.unlink()
    notes = "\n".join(inspect_dataset(dataset).notes)
    assert "2 episode(s) in flight were lost when a recording stopped (episode 1, 4)" in notes


def test_info_totals_that_do_not_match(dataset):
    info = json.loads((dataset / INFO).read_text())
    info["totals"]["steps"] += 1
    info["totals"]["outcomes"]["success"] += 1
    (dataset / INFO).write_text(json.dumps(info))
    report = inspect_dataset(dataset)
    assert_problem(report, dataset / INFO, "totals.steps")
    assert_problem(report, dataset / INFO, "totals.outcomes")
    assert len(report.problems) == 2


def test_a_row_that_does_not_match_its_file(dataset):
    rows = read_rows(dataset)
    rows[2]["steps"] += 1
    (dataset / EPISODES).write_text("".join(json.dumps(row) + "\n" for row in rows))
    report = inspect_dataset(dataset)
    assert_problem(report, dataset / episode_file(2), "steps")
    assert_problem(report, dataset / INFO, "totals.steps")


def test_a_torn_and_a_broken_episodes_jsonl(dataset):
    path = dataset / EPISODES
    path.write_text(path.read_text() + '{"episode": 3, "fi')
    assert_problem(inspect_dataset(dataset), path, "cut short")
    path.write_text('not json\n' + path.read_text())
    assert_problem(inspect_dataset(dataset), path, "not JSON")


def test_a_folder_that_is_not_a_dataset(tmp_path):
    report = inspect_dataset(tmp_path)
    assert_problem(report, tmp_path, "not a qrkit dataset")
    assert report.episodes == 0 and report.success_rate is None
    assert_problem(inspect_dataset(tmp_path / "nowhere"), tmp_path / "nowhere", "no such folder")


def test_a_data_section_crc_is_checked(episode, tmp_path):
    """Another writer's data-section CRC must hold too."""
    path = tmp_path / "crc.mcap"
    rewrite(episode, path, enable_data_crcs=True)
    assert inspect_episode(path).ok
    data = bytearray(path.read_bytes())
    metadata_value = data.index(b"episode_seed") + len("episode_seed") + 4  # the value's first digit
    data[metadata_value] ^= 1
    path.write_bytes(bytes(data))
    assert_problem(inspect_episode(path), path, "data section", "CRC")

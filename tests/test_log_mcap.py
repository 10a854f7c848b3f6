"""EpisodeWriter: one real NavEnv episode as a ROS 2 MCAP file, checked with mcap, rosbags and rerun."""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import subprocess
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, DataEnd, Footer
from mcap.stream_reader import CRCValidationError, StreamReader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

import qrkit
from qrkit.config import preset
from qrkit.log import messages as msg
from qrkit.log.schema import schema_text
from qrkit.log.writer import EpisodeWriter
from qrkit.provenance import provenance
from qrkit.rollout.policies import ScriptedPolicy
from qrkit.sim import NavEnv, StepRecord, World
from qrkit.sim.reward import TERMS

SEED = 7  # the scripted policy reaches the goal in a few dozen steps on this small world
EPISODE = 3
CONFIG = preset("small")
PERIOD_NS = round(CONFIG.robot.control_period * 1e9)


@dataclass
class Recording:
    data: bytes
    records: list[StepRecord]
    world: dict


def record_episode(config=CONFIG, seed: int = SEED, episode: int = EPISODE) -> Recording:
    """Run the scripted policy in a fresh env and write the episode to memory."""
    env = NavEnv(config)
    try:
        policy = ScriptedPolicy(config)
        policy.reset(seed)
        observation, _ = env.reset(seed=seed)
        records = [env.last_record]
        stream = io.BytesIO()
        with EpisodeWriter(stream, config, episode, seed, env.world, provenance()) as writer:
            writer.write(env.last_record)
            while not (records[-1].terminated or records[-1].truncated):
                observation, *_ = env.step(policy.act(observation))
                records.append(env.last_record)
                writer.write(env.last_record)
        return Recording(stream.getvalue(), records, env.world.to_dict())
    finally:
        env.close()


@pytest.fixture(scope="module")
def recording() -> Recording:
    rec = record_episode()
    assert 20 <= len(rec.records) - 1 <= 60  # a real episode, short enough to test quickly
    return rec


@pytest.fixture(scope="module")
def steps(recording) -> int:
    return len(recording.records) - 1


@pytest.fixture(scope="module")
def reader(recording):
    return make_reader(io.BytesIO(recording.data))


@pytest.fixture(scope="module")
def summary(reader):
    return reader.get_summary()


@pytest.fixture(scope="module")
def file_messages(recording):
    """(topic, log_time, publish_time, sequence, data) in file order."""
    reader = make_reader(io.BytesIO(recording.data))
    return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _, c, m in reader.iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def episode_path(recording, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "episode.mcap"
    path.write_bytes(recording.data)
    return path


# -- the MCAP container ---------------------------------------------------------------------


def test_header_profile_and_library(reader):
    header = reader.get_header()
    assert header.profile == "ros2"
    assert header.library == f"qrkit {qrkit.__version__}"


def test_topics_and_schemas(summary):
    channels = {c.topic: c for c in summary.channels.values()}
    assert {topic: summary.schemas[c.schema_id].name for topic, c in channels.items()} == msg.TOPIC_TYPES
    assert list(channels) == list(msg.TOPIC_TYPES)  # registered in the documented order
    assert {c.message_encoding for c in channels.values()} == {"cdr"}
    assert len(summary.schemas) == len(set(msg.TOPIC_TYPES.values())) == 8
    for s in summary.schemas.values():
        assert s.encoding == "ros2msg"
        assert s.data == schema_text(s.name).encode()


def test_chunks_are_zstd_compressed(summary):
    assert summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert all(c.compressed_size < c.uncompressed_size for c in summary.chunk_indexes)
    assert all(c.message_index_offsets for c in summary.chunk_indexes)  # message indexes written


def test_crcs_are_written_and_valid(recording):
    records = list(StreamReader(io.BytesIO(recording.data), validate_crcs=True, emit_chunks=True).records)
    [data_end] = [r for r in records if isinstance(r, DataEnd)]
    [footer] = [r for r in records if isinstance(r, Footer)]
    data_end_offset = footer.summary_start - 13  # opcode, length, crc32: the record before the summary
    assert recording.data[data_end_offset] == 0x0F  # the DataEnd opcode
    assert data_end.data_section_crc == zlib.crc32(recording.data[:data_end_offset]) != 0
    chunks = [r for r in records if isinstance(r, Chunk)]
    assert chunks and all(c.uncompressed_crc != 0 for c in chunks)


def test_data_section_crc_catches_a_flipped_byte_outside_chunks(recording):
    needle = b'"max_steps": 150'
    assert recording.data.count(needle) == 1  # in the (uncompressed) metadata record
    damaged = recording.data.replace(needle, needle[:-1] + b"1")
    with pytest.raises(CRCValidationError):
        list(StreamReader(io.BytesIO(damaged), validate_crcs=True).records)


def test_statistics_match_the_messages(summary, file_messages, steps):
    stats = summary.statistics
    topic_of = {c.id: c.topic for c in summary.channels.values()}
    counted = dict.fromkeys(msg.TOPIC_TYPES, 0)
    for topic, *_ in file_messages:
        counted[topic] += 1
    assert {topic_of[cid]: n for cid, n in stats.channel_message_counts.items()} == counted
    assert counted == {
        msg.IMAGE: steps + 1, msg.CAMERA_INFO: steps + 1, msg.SCAN: steps + 1, msg.ODOM: steps + 1,
        msg.TF: steps + 1, msg.STEP: steps + 1, msg.CMD_VEL: steps, msg.TF_STATIC: 4, msg.WORLD: 1,
    }
    assert stats.message_count == len(file_messages) == 7 * steps + 11
    assert (stats.channel_count, stats.schema_count) == (9, 8)
    assert (stats.metadata_count, stats.attachment_count) == (1, 1)
    assert stats.chunk_count == len(summary.chunk_indexes)
    assert (stats.message_start_time, stats.message_end_time) == (0, steps * PERIOD_NS)


def test_log_times_are_sim_time(file_messages, steps):
    times: dict[str, list[int]] = {topic: [] for topic in msg.TOPIC_TYPES}
    for topic, log_time, publish_time, sequence, _ in file_messages:
        assert publish_time == log_time
        assert sequence == len(times[topic])
        times[topic].append(log_time)
    state_times = [k * PERIOD_NS for k in range(steps + 1)]
    for topic in msg.per_step_topics():
        assert times[topic] == state_times, topic
    assert times[msg.CMD_VEL] == state_times[:-1]  # stamped when issued, at the previous state
    assert times[msg.TF_STATIC] == [0] * 4
    assert times[msg.WORLD] == [0]
    log_times = [m[1] for m in file_messages]
    assert log_times == sorted(log_times)


def test_record_times_are_step_times(recording):
    assert [r.sim_time_ns for r in recording.records] == [k * 500_000_000 for k in range(len(recording.records))]


def test_metadata_record(reader):
    records = list(reader.iter_metadata())
    assert [m.name for m in records] == ["qrkit"]
    metadata = records[0].metadata
    assert metadata == {
        "format_version": "2",
        "config": json.dumps(CONFIG.to_dict(), sort_keys=True),
        "episode": str(EPISODE),
        "episode_seed": str(SEED),
        **provenance(),
    }
    assert json.loads(metadata["config"]) == CONFIG.to_dict()
    assert {"qrkit_version", "pybullet_version", "numpy_version", "mcap_version"} <= set(metadata)


def test_world_attachment(reader, recording):
    attachments = list(reader.iter_attachments())
    assert [a.name for a in attachments] == ["world.json"]
    world = attachments[0]
    assert world.media_type == "application/json"
    assert (world.log_time, world.create_time) == (0, 0)
    assert json.loads(world.data) == recording.world
    assert world.data == json.dumps(recording.world, sort_keys=True).encode()


# -- an independent reader: rosbags ------------------------------------------------------------


@pytest.fixture(scope="module")
def rosbags_messages(episode_path):
    """topic → [(log time, deserialized message, raw payload, re-serialized payload)]."""
    out: dict[str, list] = {}
    with AnyReader([episode_path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as anyreader:
        connections = {c.topic: (c.msgtype, c.msgcount) for c in anyreader.connections}
        for connection, timestamp, raw in anyreader.messages():
            message = anyreader.deserialize(raw, connection.msgtype)
            again = bytes(anyreader.typestore.serialize_cdr(message, connection.msgtype))
            out.setdefault(connection.topic, []).append((timestamp, message, bytes(raw), again))
    out["connections"] = connections
    return out


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_rosbags_sees_every_topic(rosbags_messages, steps):
    assert rosbags_messages["connections"] == {
        topic: (type_name, {msg.TF_STATIC: 4, msg.WORLD: 1, msg.CMD_VEL: steps}.get(topic, steps + 1))
        for topic, type_name in msg.TOPIC_TYPES.items()
    }


def test_rosbags_reserializes_every_message_to_the_same_bytes(rosbags_messages):
    count = 0
    for topic in msg.TOPIC_TYPES:
        for _, _, raw, again in rosbags_messages[topic]:
            assert again == raw, topic
            count += 1
    assert count == sum(n for _, n in rosbags_messages["connections"].values())


def test_header_stamps_equal_log_times(rosbags_messages):
    for topic in msg.TOPIC_TYPES:
        for timestamp, message, _, _ in rosbags_messages[topic]:
            headers = ([t.header for t in message.transforms] if topic in (msg.TF, msg.TF_STATIC)
                       else [m.header for m in message.markers] if topic == msg.WORLD else [message.header])
            assert headers and [_stamp_ns(h) for h in headers] == [timestamp] * len(headers), topic


def test_image_messages(rosbags_messages, recording):
    messages = rosbags_messages[msg.IMAGE]
    assert len(messages) == len(recording.records)
    for (_, image, _, _), record in zip(messages, recording.records):
        assert image.header.frame_id == "camera_optical_frame"
        assert (image.height, image.width) == record.frame.shape == (80, 80)
        assert image.encoding == "mono8"
        assert image.is_bigendian == 0
        assert image.step == 80
        assert image.data.dtype == np.uint8
        np.testing.assert_array_equal(image.data.reshape(image.height, image.width), record.frame)


def test_scan_messages(rosbags_messages, recording):
    messages = rosbags_messages[msg.SCAN]
    assert len(messages) == len(recording.records)
    f32 = np.float32
    for (_, scan, _, _), record in zip(messages, recording.records):
        assert scan.header.frame_id == "laser"
        assert f32(scan.angle_min) == f32(-math.pi / 2)
        assert f32(scan.angle_max) == f32(math.pi / 2)
        assert f32(scan.angle_increment) == f32(math.pi / 179)
        assert scan.time_increment == 0.0
        assert f32(scan.scan_time) == f32(0.5)
        assert f32(scan.range_min) == f32(0.1)
        assert f32(scan.range_max) == f32(10.0)
        assert scan.ranges.dtype == np.float32
        assert scan.ranges.shape == (180,)
        assert scan.ranges.tobytes() == record.scan.astype(np.float32).tobytes()
        assert len(scan.intensities) == 0


def _yaw_quaternion(yaw: float) -> list[float]:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


def test_odometry_messages(rosbags_messages, recording):
    messages = rosbags_messages[msg.ODOM]
    assert len(messages) == len(recording.records)
    for (_, odom, _, _), record in zip(messages, recording.records):
        assert odom.header.frame_id == "odom"
        assert odom.child_frame_id == "base_link"
        p, q = odom.pose.pose.position, odom.pose.pose.orientation
        assert [p.x, p.y, p.z] == [record.pose[0], record.pose[1], 0.0]
        assert [q.x, q.y, q.z, q.w] == _yaw_quaternion(record.pose[2])
        assert not odom.pose.covariance.any() and odom.pose.covariance.shape == (36,)
        linear, angular = odom.twist.twist.linear, odom.twist.twist.angular
        assert [linear.x, angular.z] == list(record.twist)
        assert [linear.y, linear.z, angular.x, angular.y] == [0.0] * 4
        assert not odom.twist.covariance.any() and odom.twist.covariance.shape == (36,)


def test_tf_messages(rosbags_messages, recording):
    messages = rosbags_messages[msg.TF]
    assert len(messages) == len(recording.records)
    for (_, tf, _, _), record in zip(messages, recording.records):
        assert len(tf.transforms) == 1
        transform = tf.transforms[0]
        assert (transform.header.frame_id, transform.child_frame_id) == ("odom", "base_link")
        t, q = transform.transform.translation, transform.transform.rotation
        assert [t.x, t.y, t.z] == [record.pose[0], record.pose[1], 0.0]
        assert [q.x, q.y, q.z, q.w] == _yaw_quaternion(record.pose[2])


def test_tf_static_messages_make_one_tree_with_tf(rosbags_messages):
    static = {}
    for timestamp, tf, _, _ in rosbags_messages[msg.TF_STATIC]:
        assert timestamp == 0
        [transform] = tf.transforms
        t, q = transform.transform.translation, transform.transform.rotation
        static[transform.header.frame_id, transform.child_frame_id] = ([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])
    still = [0.0, 0.0, 0.0, 1.0]
    assert static == {
        ("map", "odom"): ([0.0, 0.0, 0.0], still),
        ("base_link", "camera_link"): ([CONFIG.robot.length / 2, 0.0, CONFIG.camera.mount_height], still),
        ("camera_link", "camera_optical_frame"): ([0.0, 0.0, 0.0], [-0.5, 0.5, -0.5, 0.5]),
        ("base_link", "laser"): ([0.0, 0.0, CONFIG.lidar.mount_height], still),
    }
    parents = {child: parent for parent, child in static} | {"base_link": "odom"}  # /tf gives odom → base_link
    frames = {rosbags_messages[topic][0][1].header.frame_id for topic in (msg.IMAGE, msg.CAMERA_INFO, msg.SCAN)}
    for frame in frames | {"base_link"}:
        chain = [frame]
        while chain[-1] in parents:
            chain.append(parents[chain[-1]])
        assert chain[-1] == "map", chain  # every frame a message names hangs from the map


def test_optical_rotation_turns_camera_axes_into_optical_axes():
    x, y, z, w = msg.OPTICAL_ROTATION
    rotation = np.array([  # the rotation matrix of the unit quaternion (x, y, z, w)
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    # optical z is camera_link's x (forward), optical x its -y (right), optical y its -z (down)
    np.testing.assert_allclose(rotation @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(rotation @ [1, 0, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(rotation @ [0, 1, 0], [0, 0, -1], atol=1e-12)


def test_camera_info_projects_as_the_renderer_draws(rosbags_messages, recording):
    messages = rosbags_messages[msg.CAMERA_INFO]
    assert [t for t, *_ in messages] == [record.sim_time_ns for record in recording.records]
    _, info, _, _ = messages[0]
    assert info.header.frame_id == "camera_optical_frame"
    assert (info.height, info.width) == (CONFIG.camera.height, CONFIG.camera.width)
    assert info.distortion_model == "plumb_bob" and not info.d.any()
    focal = 40 / math.tan(math.radians(CONFIG.camera.fov_deg) / 2)  # 40 px: half of 80, for the 90° view
    k = info.k.reshape(3, 3)
    assert k.tolist() == [[focal, 0, 39.5], [0, focal, 39.5], [0, 0, 1]]
    assert info.p.reshape(3, 4)[:, :3].tolist() == k.tolist() and not info.p.reshape(3, 4)[:, 3].any()
    # a point on the optical axis lands on the image centre; one at the edge of the 90° view on its border
    u, v, scale = k @ [0.0, 0.0, 1.0]
    assert (u / scale, v / scale) == (39.5, 39.5)
    u, _, scale = k @ [1.0, 0.0, 1.0]
    assert u / scale == pytest.approx(79.5)


def test_world_markers_draw_the_world_json_world(rosbags_messages, recording):
    [(timestamp, array, _, _)] = rosbags_messages[msg.WORLD]
    assert timestamp == 0
    world = World.from_dict(recording.world)
    by_ns: dict[str, list] = {}
    for marker in array.markers:
        by_ns.setdefault(marker.ns, []).append(marker)
        assert marker.action == 0 and marker.lifetime.sec == marker.lifetime.nanosec == 0
    assert [m.id for m in array.markers] == list(range(len(array.markers)))  # unique ids
    assert {ns: len(ms) for ns, ms in by_ns.items()} == {"walls": 4, "obstacles": len(world.obstacles), "goal": 1,
                                                        "robot": 1}
    centres = [[m.pose.position.x, m.pose.position.y] for m in by_ns["obstacles"]]
    assert centres == world.obstacles.tolist()
    assert {(m.type, m.scale.x, m.scale.z, m.header.frame_id) for m in by_ns["obstacles"]} == {
        (1, world.obstacle_size, world.obstacle_size, "map")}
    [goal] = by_ns["goal"]
    assert (goal.type, goal.pose.position.x, goal.pose.position.y, goal.scale.x) == (
        3, world.goal[0], world.goal[1], 2 * world.goal_radius)
    walls = [(m.pose.position.x - m.scale.x / 2, m.pose.position.y - m.scale.y / 2,
              m.pose.position.x + m.scale.x / 2, m.pose.position.y + m.scale.y / 2) for m in by_ns["walls"]]
    np.testing.assert_allclose(walls, world.wall_boxes, atol=1e-12)
    [robot] = by_ns["robot"]
    assert (robot.header.frame_id, robot.frame_locked) == ("base_link", True)  # it rides with the car


def test_latched_topics_are_offered_transient_local(episode_path):
    with AnyReader([episode_path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as anyreader:
        durability = {c.topic: [q.durability.name for q in c.ext.offered_qos_profiles] for c in anyreader.connections}
    assert durability == {topic: ["TRANSIENT_LOCAL" if topic in (msg.TF_STATIC, msg.WORLD) else "VOLATILE"]
                          for topic in msg.TOPIC_TYPES}


def test_cmd_vel_messages(rosbags_messages, recording):
    messages = rosbags_messages[msg.CMD_VEL]
    assert len(messages) == len(recording.records) - 1
    for (timestamp, twist, _, _), record in zip(messages, recording.records[1:]):
        assert timestamp == (record.step - 1) * PERIOD_NS
        assert twist.header.frame_id == "base_link"
        v, w = CONFIG.robot.actions[record.action]
        assert [twist.twist.linear.x, twist.twist.angular.z] == [v, w]
        assert [twist.twist.linear.y, twist.twist.linear.z, twist.twist.angular.x, twist.twist.angular.y] == [0.0] * 4


def test_step_messages(rosbags_messages, recording):
    messages = rosbags_messages[msg.STEP]
    assert len(messages) == len(recording.records)
    for (timestamp, step, _, _), record in zip(messages, recording.records):
        assert timestamp == record.sim_time_ns
        assert step.header.frame_id == "base_link"
        assert (step.episode, step.step, step.action) == (EPISODE, record.step, record.action)
        assert step.reward == record.reward
        assert [getattr(step, f"reward_{name}") for name in TERMS] == [record.reward_terms[n] for n in TERMS]
        assert (step.terminated, step.truncated) == (record.terminated, record.truncated)
        assert step.outcome == (record.outcome or "")
        assert step.goal_distance == float(record.goal[0])
        assert step.goal_angle == float(record.goal[1])
        assert step.path_length == record.path_length
    first, last = messages[0][1], messages[-1][1]
    assert (first.step, first.action, first.reward, first.outcome) == (0, -1, 0.0, "")
    assert (last.terminated, last.truncated, last.outcome) == (True, False, "success")
    assert last.reward_goal == CONFIG.reward.goal_reward


# -- determinism and other tools ---------------------------------------------------------------


def test_same_config_and_seed_give_identical_bytes(recording):
    first, second = record_episode(), record_episode()
    assert hashlib.sha256(first.data).hexdigest() == hashlib.sha256(second.data).hexdigest()
    assert first.data == recording.data
    assert record_episode(seed=SEED + 1).data != recording.data


RERUN = Path(sys.executable).parent / "rerun"


@pytest.mark.skipif(not RERUN.exists(), reason=f"no rerun CLI at {RERUN}")
def test_rerun_mcap_check_full(episode_path, tmp_path):
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    result = subprocess.run([str(RERUN), "mcap", "check", "--full", str(episode_path)],
                            capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    for topic in msg.TOPIC_TYPES:
        assert topic in result.stdout
    # the check can fail: a damaged file is reported
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(episode_path.read_bytes()[:-100])
    bad = subprocess.run([str(RERUN), "mcap", "check", "--full", str(broken)],
                         capture_output=True, text=True, timeout=120, env=env)
    assert bad.returncode != 0


@pytest.mark.skipif(not RERUN.exists(), reason=f"no rerun CLI at {RERUN}")
def test_rerun_import_sees_a_pinhole_and_the_frame_tree(episode_path, tmp_path):
    """Rerun's own MCAP import turns /camera/camera_info into a Pinhole and /tf, /tf_static into
    transforms between the frames the messages name (it keeps /world as a message: it draws no markers)."""
    from rerun.chunk import RrdReader

    rrd = tmp_path / "episode.rrd"
    result = subprocess.run([str(RERUN), "mcap", "convert", str(episode_path), "-o", str(rrd)], capture_output=True,
                            text=True, timeout=120, env={**os.environ, "RERUN_ANALYTICS": "0"})
    assert result.returncode == 0, result.stdout + result.stderr
    columns: dict[str, dict] = {}
    for chunk in RrdReader(str(rrd)).stream():
        batch = chunk.to_record_batch()
        for field in batch.schema:
            columns.setdefault(str(chunk.entity_path), {}).setdefault(field.name, []).extend(
                batch.column(field.name).to_pylist())
    pinhole = columns[msg.CAMERA_INFO]
    assert {str(v) for v in _flat(pinhole["Pinhole:parent_frame"])} == {"camera_optical_frame"}
    assert _flat(pinhole["Pinhole:resolution"])[:2] == [80.0, 80.0]
    focal = 40 / math.tan(math.radians(CONFIG.camera.fov_deg) / 2)
    assert _flat(pinhole["Pinhole:image_from_camera"])[:9] == pytest.approx([focal, 0, 0, 0, focal, 0, 39.5, 39.5, 1])
    pairs = set()
    for topic in (msg.TF, msg.TF_STATIC):
        pairs |= set(zip(map(str, _flat(columns[topic]["Transform3D:parent_frame"])),
                         map(str, _flat(columns[topic]["Transform3D:child_frame"]))))
    assert pairs == {("odom", "base_link"), ("map", "odom"), ("base_link", "camera_link"),
                     ("camera_link", "camera_optical_frame"), ("base_link", "laser")}


def _flat(values) -> list:
    out = []
    for value in values:
        out.extend(_flat(value) if isinstance(value, list) else [value])
    return [v for v in out if v is not None]

"""A ROS bag recorded elsewhere as a qrkit dataset (`qrkit import BAG --out DIR`), read with `rosbags`.

A ROS 2 bag (a folder with metadata.yaml, or one .mcap or .db3 file) or a ROS 1 .bag becomes a dataset
that `train --dataset` (and `--offline`), `info`, `view` and `qrkit.Dataset` read like a recording:

- Topics are found by type, one per role, or named with `topics={"scan": "/front/scan"}`:
  scan `sensor_msgs/msg/LaserScan`, odom `nav_msgs/msg/Odometry`, cmd `geometry_msgs/msg/Twist` or
  `TwistStamped` (these three are required), image `sensor_msgs/msg/Image` or `CompressedImage`, goal
  `geometry_msgs/msg/PoseStamped` (or `goal=(x, y)`).
- States are taken every `robot.control_period` s of bag time (receive times) from the moment every topic
  used has a message until the first of them ends: the pose interpolated from odometry, the newest scan
  (resampled to the task's beams), image (80×80 gray) and goal. Each step's action is the Table I action
  nearest the command held over that period (the mapping error is reported and kept in info.json).
- Table II's reward is recomputed by `qrkit.sim.reward` from the scan (nearest return: obstacle term;
  a return inside the task robot's outline: collision) and the odometry (progress to the goal).
- Episodes follow `rosbag_steps.split_episodes`: one per goal, ending at success, collision, the task's
  max_steps or the end of that goal's stretch of the bag.
- Every file, row and info.json's `recording` carry `imported_from`; the dataset's README.md card says
  what could not be recovered (the world: `qrkit verify` does not apply).
"""

from __future__ import annotations

import contextlib
import math
import os
import sqlite3
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from qrkit.config import SimConfig
from qrkit.files import LOCK_FILE, output_file, write_atomically
from qrkit.interop import rosbag_steps as steps
from qrkit.interop.rosbag_card import card_text
from qrkit.interop.rosbag_files import check_bag_files, check_ros1_chunks
from qrkit.interop.rosbag_steps import BagImportError
from qrkit.log.dataset import INFO, DatasetError, read_info
from qrkit.log.recorder import DatasetAppender, EpisodeFile
from qrkit.log.writer import IMPORTED
from qrkit.provenance import provenance
from qrkit.sim.world import World

if TYPE_CHECKING:  # rosbags is optional (qrkit[ros]) and loads only when a bag is imported
    from rosbags.highlevel import AnyReader

__all__ = ["BagImport", "BagImportError", "ROLE_TYPES", "import_bag"]

ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "scan": ("sensor_msgs/msg/LaserScan",),
    "odom": ("nav_msgs/msg/Odometry",),
    "cmd": ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped"),
    "image": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "goal": ("geometry_msgs/msg/PoseStamped",),
}
"""Each role a topic can play, and the message types that can play it."""
REQUIRED_ROLES = ("scan", "odom", "cmd")
MAX_STEPS = 100_000
"""The most control steps one bag may span (about 14 h at 0.5 s): every state is held in memory."""
MAX_MESSAGES = 5_000_000
"""The most messages read per role (odometry at 100 Hz for 14 h)."""
MAX_MESSAGE_BYTES = 1 << 26
CARD = "README.md"
_GOAL_MOVED = 1e-3  # metres: a goal message further than this from the last one is a new goal
_ABSURD = 1e6  # no pose (m) or command (m/s, rad/s) is this large: a message that says so is left out


@dataclass
class BagImport:
    """What `import_bag` wrote and how the bag mapped onto the task."""

    root: Path
    rows: list[dict[str, Any]]
    source: str
    """The bag, as `imported_from` names it."""
    topics: dict[str, str]
    """role → 'topic (type)' for each role used."""
    goal: str
    states: int
    """States on the bag's timeline (every control period); the episodes use those not at the goal or touching."""
    seconds: float
    commands: dict[str, float]
    """The command → action mapping error over the imported steps: mean and max |Δv| (m/s) and |Δω| (rad/s),
    and the share of commands within 0.01 of their action."""
    image: str | None
    """The image topic, or None: the frames are zeros."""
    notes: list[str] = field(default_factory=list)

    @property
    def card(self) -> Path:
        return self.root / CARD


@dataclass
class _Stream:
    """One role's messages from the first pass: bag times and, for odom, cmd and goal, their values."""

    topic: str
    msgtype: str
    connections: list
    times: list[int] = field(default_factory=list)
    values: list[tuple[float, ...]] = field(default_factory=list)
    frame_id: str | None = None
    dropped: int = 0


def import_bag(bag: str | Path, out: str | Path, config: SimConfig, *, goal: tuple[float, float] | None = None,
               topics: dict[str, str] | None = None, image: bool = True, overwrite: bool = False) -> BagImport:
    """Write the bag at `bag` as the dataset `out` for the task `config`; see the module docstring."""
    bag, out = Path(bag), Path(out)
    config.validate()
    overrides = dict(topics or {})
    for role in overrides:
        if role not in ROLE_TYPES:
            raise BagImportError(f"--topic {role}=…: no such role (roles: {', '.join(ROLE_TYPES)})")
    if goal is not None:
        if len(goal) != 2 or not all(math.isfinite(c) and abs(c) < _ABSURD for c in goal):
            raise BagImportError(f"--goal {goal}: give two numbers X,Y in metres, each within ±{_ABSURD:g}")
        if "goal" in overrides:
            raise BagImportError("give either --goal or --topic goal=NAME, not both")
    if not image and "image" in overrides:
        raise BagImportError("give either --no-image or --topic image=NAME, not both")
    _check_out(out, overwrite)  # before reading: a bag can take minutes
    period_ns = round(config.robot.control_period * 1e9)
    if period_ns < 1_000_000:
        raise BagImportError(f"robot.control_period {config.robot.control_period:g} s: a bag's steps need at "
                             "least 1 ms")
    with _open_bag(bag) as reader:
        chosen = _choose_topics(bag, reader, overrides, goal_given=goal is not None, image=image)
        streams = _first_pass(bag, reader, chosen)
        at = _timeline(bag, streams, period_ns)
        scans, frames, uncovered = _second_pass(bag, reader, streams, at, config)
    states = _states(streams, at, scans, frames, goal, config)
    episodes = steps.split_episodes(states["success"], states["touching"], states["stretch"], config.episode.max_steps)
    if not episodes:
        raise BagImportError(f"{bag}: no episode: each of its {len(at)} states is at the goal or touches something, "
                             "or no goal lasts a step")
    result = BagImport(
        root=out, rows=[], source=f"{_kind(bag)} {bag.name}",
        topics={role: f"{stream.topic} ({stream.msgtype})" for role, stream in streams.items()},
        goal=f"--goal {goal[0]:g},{goal[1]:g}" if goal is not None else f"{streams['goal'].topic}",
        states=len(at), seconds=(int(at[-1]) - int(at[0])) / 1e9,
        commands=steps.mapping_error(states, episodes, config),
        image=streams["image"].topic if "image" in streams else None,
        notes=_notes(streams, states, uncovered, config))
    _write(result, episodes, states, at, config, overwrite)
    return result


def _check_out(out: Path, overwrite: bool) -> None:
    """What `DatasetAppender` would refuse, said before the bag is read."""
    if os.path.lexists(out) and not out.is_dir():
        raise DatasetError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(entry.name != LOCK_FILE for entry in out.iterdir()):
        if not overwrite:
            raise DatasetError(f"{out}: exists and is not empty; pass --overwrite to replace it")
        if not (out / INFO).exists():
            raise DatasetError(f"{out}: not a qrkit dataset; refusing to delete it for --overwrite")
    card = out / CARD
    if os.path.lexists(card):
        if not card.is_file() or card.is_symlink():
            raise DatasetError(f"{card}: exists and is not a regular file; move it away first")
        recording = read_info(out).get("recording") if (out / INFO).exists() else None
        if not isinstance(recording, dict) or recording.get("card") != CARD:
            raise DatasetError(f"{card}: not a card qrkit import wrote; move it away first (it would be replaced)")


# -- Reading the bag ---------------------------------------------------------------------------


def _kind(bag: Path) -> str:
    if bag.suffix == ".bag":
        return "ROS 1 bag"
    storage = {".mcap": "MCAP", ".db3": "sqlite3"}
    if bag.is_dir():
        suffixes = {path.suffix for path in bag.iterdir()}
        return "ROS 2 bag (" + ", ".join(storage[s] for s in sorted(suffixes & set(storage))) + ")"
    return f"ROS 2 bag ({storage.get(bag.suffix, bag.suffix)})"


@contextlib.contextmanager
def _rosbags_errors(where: str) -> Iterator[None]:
    """Whatever rosbags raises on a damaged bag, as one line naming `where`. Only rosbags' own calls run
    inside, so no error of qrkit's is mistaken for the bag's."""
    import zstandard
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    try:
        yield
    except (AnyReaderError, Ros1Error, Ros2Error, SerdeError, TypesysError, sqlite3.Error, struct.error, EOFError,
            ValueError, KeyError, IndexError, TypeError, AttributeError, AssertionError, OverflowError,
            RecursionError, FileNotFoundError, zstandard.ZstdError,
            RuntimeError) as exc:  # RuntimeError: lz4's word for a damaged frame
        text = " ".join(str(exc).split())[:300]
        raise BagImportError(f"{where}: {type(exc).__name__}: {text}") from None


@contextlib.contextmanager
def _open_bag(bag: Path) -> Iterator[AnyReader]:
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.rosbag1 import Reader as Ros1Reader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise BagImportError("rosbags is not installed: pip install 'qrkit[ros]'") from None
    if not bag.exists():
        raise BagImportError(f"{bag}: no such bag")
    if bag.is_dir() and not (bag / "metadata.yaml").is_file():
        raise BagImportError(f"{bag}: a folder without metadata.yaml is not a ROS 2 bag (a single bag file ends "
                             "in .mcap, .db3 or .bag)")
    check_bag_files(bag)
    with _rosbags_errors(f"{bag}: not a readable ROS bag"):
        # Bags without message definitions (older sqlite3 ones) are read with the standard ROS 2 types.
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    ros1 = [one for one in reader.readers if isinstance(one, Ros1Reader)]
    if ros1:
        check_ros1_chunks(bag, [info.pos for one in ros1 for info in one.chunk_infos])
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def _choose_topics(bag: Path, reader: AnyReader, overrides: dict[str, str], *, goal_given: bool,
                   image: bool) -> dict[str, _Stream]:
    with _rosbags_errors(f"{bag}: not a readable ROS bag"):
        topics = {name: (info.msgtype, list(info.connections)) for name, info in reader.topics.items()}
    chosen: dict[str, _Stream] = {}
    for role, types in ROLE_TYPES.items():
        if (role == "goal" and goal_given) or (role == "image" and not image):
            continue
        wanted = " or ".join(types)
        if role in overrides:
            name = overrides[role]
            if name not in topics:
                raise BagImportError(f"--topic {role}={name}: {bag} has no topic {name!r} ({_listing(topics)})")
            if topics[name][0] not in types:
                raise BagImportError(f"--topic {role}={name}: {name} is {topics[name][0]}, the {role} needs {wanted}")
            candidates = [name]
        else:
            candidates = [name for name, (msgtype, _) in sorted(topics.items()) if msgtype in types]
        if len(candidates) > 1:
            raise BagImportError(f"{bag}: several {role} topics ({', '.join(candidates)}); choose one with "
                                 f"--topic {role}=NAME" + (" or --no-image" if role == "image" else ""))
        if not candidates:
            if role == "goal":
                raise BagImportError(f"{bag}: no goal: give --goal X,Y or a {wanted} topic (--topic goal=NAME); "
                                     f"{_listing(topics)}")
            if role in REQUIRED_ROLES:
                raise BagImportError(f"{bag}: no {wanted} topic for the {role} role; name one with --topic "
                                     f"{role}=NAME ({_listing(topics)})")
            continue
        name = candidates[0]
        msgtype, connections = topics[name]
        assert msgtype is not None  # it is one of the role's types
        chosen[role] = _Stream(topic=name, msgtype=msgtype, connections=connections)
    return chosen


def _listing(topics: dict) -> str:
    shown = [f"{name} {msgtype}" for name, (msgtype, _) in sorted(topics.items())]
    return "the bag has " + (", ".join(shown[:8]) + (f" and {len(shown) - 8} more" if len(shown) > 8 else "")
                             if shown else "no topics")


def _messages(bag: Path, reader: AnyReader, streams: dict[str, _Stream]) -> Iterator[tuple[str, int, bytes]]:
    """(role, bag time, raw message) of every chosen topic, in bag-time order, sizes bounded."""
    roles = {stream.topic: role for role, stream in streams.items()}
    connections = [c for stream in streams.values() for c in stream.connections]
    with _rosbags_errors(f"{bag}: not a readable ROS bag"):
        iterator = iter(reader.messages(connections=connections))
    while True:
        with _rosbags_errors(f"{bag}: a damaged message"):
            item = next(iterator, None)
        if item is None:
            return
        connection, time_ns, raw = item
        if not isinstance(raw, bytes) or not isinstance(time_ns, int) \
                or not 0 <= time_ns < 1 << 63:
            raise BagImportError(f"{bag}: a damaged {connection.topic} message (its data or time is not a ROS "
                                 "message's)")
        if len(raw) > MAX_MESSAGE_BYTES:
            raise BagImportError(f"{bag}: {connection.topic} message at {time_ns} ns has {len(raw)} bytes "
                                 f"(at most {MAX_MESSAGE_BYTES})")
        yield roles[connection.topic], time_ns, raw


def _decode(bag: Path, reader: AnyReader, stream: _Stream, time_ns: int, raw: bytes) -> Any:
    with _rosbags_errors(f"{bag}: {stream.topic} message at {time_ns} ns does not decode"):
        return reader.deserialize(raw, stream.msgtype)


@contextlib.contextmanager
def _fields(bag: Path, stream: _Stream, time_ns: int) -> Iterator[None]:
    """A message whose type a bag defines its own way may lack the standard fields: one line."""
    try:
        yield
    except (AttributeError, TypeError, ValueError, IndexError, OverflowError) as exc:
        raise BagImportError(f"{bag}: {stream.topic} message at {time_ns} ns is not a standard {stream.msgtype} "
                             f"({type(exc).__name__}: {' '.join(str(exc).split())[:200]})") from None


def _first_pass(bag: Path, reader: AnyReader, chosen: dict[str, _Stream]) -> dict[str, _Stream]:
    """Every message's bag time; the values of odometry, commands and goals (scans and images wait for
    the second pass, which decodes only those a step uses)."""
    for role, time_ns, raw in _messages(bag, reader, chosen):
        stream = chosen[role]
        if len(stream.times) >= MAX_MESSAGES:
            raise BagImportError(f"{bag}: more than {MAX_MESSAGES} messages on {stream.topic}; cut the bag first")
        if role in ("scan", "image"):
            stream.times.append(time_ns)
            continue
        message = _decode(bag, reader, stream, time_ns, raw)
        value: tuple[float, ...]  # odometry (x, y, yaw), a command (v, ω), a goal (x, y)
        with _fields(bag, stream, time_ns):
            if role == "odom":
                p, q = message.pose.pose.position, message.pose.pose.orientation
                value = (float(p.x), float(p.y), steps.quaternion_yaw(float(q.x), float(q.y), float(q.z), float(q.w)))
                frame = str(message.header.frame_id)
            elif role == "cmd":
                twist = message.twist if stream.msgtype.endswith("TwistStamped") else message
                value, frame = (float(twist.linear.x), float(twist.angular.z)), None
            else:
                p = message.pose.position
                value, frame = (float(p.x), float(p.y)), str(message.header.frame_id)
        if not all(math.isfinite(v) and abs(v) < _ABSURD for v in value):
            stream.dropped += 1
            continue
        stream.frame_id = stream.frame_id if stream.frame_id is not None else frame
        stream.times.append(time_ns)
        stream.values.append(value)
    for role, stream in chosen.items():
        if not stream.times:
            raise BagImportError(f"{bag}: {stream.topic} ({role}) has no " + ("usable " if stream.dropped else "")
                                 + "messages")
        if (np.diff(np.asarray(stream.times, np.int64)) < 0).any():  # rosbags yields them in order; a bag may lie
            raise BagImportError(f"{bag}: {stream.topic} ({role}) is not in time order")
    return chosen


def _timeline(bag: Path, streams: dict[str, _Stream], period_ns: int) -> np.ndarray:
    """The bag times of the states: every control period from when every topic has spoken (commands
    excepted: before the first one the robot is taken to stand) to when the first sensor stops."""
    starts = [s.times[0] for role, s in streams.items() if role != "cmd"]
    ends = [s.times[-1] for role, s in streams.items() if role in ("scan", "odom", "image")]
    start, end = max(starts), min(ends)
    count = (end - start) // period_ns + 1 if end >= start else 0
    if count < 2:
        raise BagImportError(f"{bag}: its topics overlap for {max(end - start, 0) / 1e9:.3g} s, less than one "
                             f"control period ({period_ns / 1e9:g} s)")
    if count > MAX_STEPS + 1:
        raise BagImportError(f"{bag}: {count - 1} control periods of {period_ns / 1e9:g} s (at most {MAX_STEPS}); "
                             "cut it into shorter bags")
    return start + period_ns * np.arange(count, dtype=np.int64)


def _second_pass(bag: Path, reader: AnyReader, streams: dict[str, _Stream], at: np.ndarray,
                 config: SimConfig) -> tuple[dict[int, steps.ScanReading], dict[int, np.ndarray], int]:
    """The scans and images the states use, decoded ({index: ScanReading}, {index: frame}), and the most
    task beams any of those scans left uncovered."""
    wanted = {role: set(steps.latest(np.asarray(streams[role].times), at).tolist())
              for role in ("scan", "image") if role in streams}
    counters = dict.fromkeys(streams, 0)
    scans: dict[int, steps.ScanReading] = {}
    frames: dict[int, np.ndarray] = {}
    layouts: dict[tuple, steps.ScanLayout] = {}
    uncovered = 0
    for role, time_ns, raw in _messages(bag, reader, streams):
        index = counters[role]
        counters[role] += 1
        if role not in wanted or index not in wanted[role]:
            continue
        stream = streams[role]
        if index >= len(stream.times) or stream.times[index] != time_ns:
            raise BagImportError(f"{bag}: {stream.topic} reads differently the second time (it changed while read)")
        message = _decode(bag, reader, stream, time_ns, raw)
        try:
            with _fields(bag, stream, time_ns):
                if role == "scan":
                    ranges = np.asarray(message.ranges, np.float32)
                    key = (len(ranges), float(message.angle_min), float(message.angle_increment))
                    if key not in layouts:
                        if len(layouts) > 64:
                            layouts.clear()  # a scan whose layout keeps changing: bounded, if slower
                        layouts[key] = steps.scan_layout(*key, config.lidar, config.robot)
                    uncovered = max(uncovered, layouts[key].uncovered)
                    scans[index] = steps.read_scan(ranges, float(message.range_min), float(message.range_max),
                                                   layouts[key], config.lidar)
                else:
                    if stream.msgtype.endswith("CompressedImage"):
                        gray = steps.compressed_gray(message.data)
                    else:
                        gray = steps.raw_gray(int(message.height), int(message.width), str(message.encoding),
                                              bool(message.is_bigendian), int(message.step), message.data)
                    frames[index] = steps.camera_frame(gray, config.camera)
        except BagImportError as exc:
            hint = " (leave the camera out with --no-image, or choose one with --topic image=NAME)" \
                if role == "image" else ""
            raise BagImportError(f"{bag}: {stream.topic} message at {time_ns} ns: {exc}{hint}") from None
    return scans, frames, uncovered


# -- States, rewards and episodes -----------------------------------------------------------------


def _states(streams: dict[str, _Stream], at: np.ndarray, scans: dict[int, steps.ScanReading],
            frames: dict[int, np.ndarray], goal: tuple[float, float] | None,
            config: SimConfig) -> dict[str, np.ndarray]:
    """Per state (the bag at each time of `at`) and per step into it, everything an episode is made of."""
    odom = streams["odom"]
    poses = steps.interpolate_poses(np.asarray(odom.times), np.asarray(odom.values), at)
    scan_index = steps.latest(np.asarray(streams["scan"].times), at)
    readings = [scans[int(i)] for i in scan_index]
    if "image" in streams:
        image_index = steps.latest(np.asarray(streams["image"].times), at)
        frame = np.stack([frames[int(i)] for i in image_index])
    else:
        frame = np.zeros((len(at), config.camera.height, config.camera.width), np.uint8)
    if goal is not None:
        goals, stretch = np.tile(np.asarray(goal, np.float64), (len(at), 1)), np.zeros(len(at), np.int64)
    else:
        values = np.asarray(streams["goal"].values)
        moved = np.r_[False, np.hypot(*np.diff(values, axis=0).T) > _GOAL_MOVED]
        which = steps.latest(np.asarray(streams["goal"].times), at)
        goals, stretch = values[which], np.cumsum(moved)[which]
    distance = np.hypot(goals[:, 0] - poses[:, 0], goals[:, 1] - poses[:, 1])
    cmd = streams["cmd"]
    period_ns = int(at[1] - at[0])
    commands = np.zeros((len(at), 2))
    commands[1:] = steps.held_means(np.asarray(cmd.times), np.asarray(cmd.values), at[:-1], period_ns)
    actions = np.full(len(at), -1, np.int64)
    actions[1:] = steps.nearest_actions(commands[1:], config.robot.actions)
    return {
        "poses": poses, "scans": np.stack([r.ranges for r in readings]),
        "clearance": np.array([r.clearance for r in readings]),
        "touching": np.array([r.touching for r in readings]), "frames": frame, "goals": goals,
        "stretch": stretch, "distance": distance, "success": distance < config.reward.goal_distance,
        "commands": commands, "actions": actions,
    }


def _notes(streams: dict[str, _Stream], states: dict, uncovered: int, config: SimConfig) -> list[str]:
    notes = [f"{s.topic}: {s.dropped} messages with values that are not finite (or beyond 1e6) were left out"
             for s in streams.values() if s.dropped]
    if uncovered:
        notes.append(f"{uncovered} of the task's {config.lidar.beams} beams lie outside the bag's scan: they read "
                     f"range_max ({config.lidar.range_max:g} m, nothing seen)")
    odom, goal = streams["odom"], streams.get("goal")
    if goal is not None and goal.frame_id != odom.frame_id:
        notes.append(f"goals are in frame {goal.frame_id!r}, odometry in {odom.frame_id!r}: taken as one frame "
                     "(no tf is applied)")
    touching = int(np.count_nonzero(states["touching"]))
    if touching:
        notes.append(f"{touching} of {len(states['touching'])} states have a scan return inside the task robot's "
                     f"outline ({config.robot.length:g} m × {config.robot.width:g} m): each is a collision")
    return notes


# -- Writing -------------------------------------------------------------------------------------


def _write(result: BagImport, episodes: list[tuple[int, int, str]], states: dict, at: np.ndarray,
           config: SimConfig, overwrite: bool) -> None:
    stamp = provenance() | {"rosbags_version": metadata.version("rosbags")}
    recording = {IMPORTED: result.source, "policy": "imported", "topics": result.topics, "goal": result.goal,
                 "bag_start_ns": int(at[0]), "bag_seconds": result.seconds, "command_mapping": result.commands,
                 "image": result.image, "card": CARD}
    reach = max(float(np.abs(states["poses"][:, :2]).max()), float(np.abs(states["goals"]).max()))
    size = 2.0 * math.ceil(reach + 1.0)  # a square around the drive: the real walls are unknown
    appender = DatasetAppender(result.root, config, recording, stamp, resume=False, overwrite=overwrite)
    try:
        for index, (first, last, outcome) in enumerate(episodes):
            world = World(size=size, obstacle_size=config.world.obstacle_size, obstacles=np.zeros((0, 2)),
                          goal=states["goals"][first].copy(), goal_radius=config.world.goal_radius,
                          start=states["poses"][first].copy(), wall_thickness=config.world.wall_thickness)
            file = EpisodeFile(result.root, index, 0, config, world,
                               stamp | {IMPORTED: result.source, "bag_time_ns": str(int(at[first]))})
            try:
                for record in steps.episode_records(states, first, last, outcome, config):
                    file.write(record)
            except BaseException:
                file.discard()
                raise
            row = file.close() | {IMPORTED: result.source}
            appender.append(row)
            result.rows.append(row)
        card = output_file(result.card, overwrite=True, option="--out")
        write_atomically(card, card_text(result, config).encode())
    finally:
        appender.close()

"""Read qrkit MCAP episodes back as numpy arrays, and as (s, a, r, s', terminated, truncated)."""

from __future__ import annotations

import io
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.reader import McapReader, make_reader

from qrkit.config import SimConfig, stored_sim_config
from qrkit.errors import QrkitError
from qrkit.files import read_regular
from qrkit.log import messages as msg
from qrkit.log.chunks import DATA_ERRORS, channel_payloads
from qrkit.log.values import value_problems
from qrkit.log.writer import METADATA_NAME, WORLD_ATTACHMENT
from qrkit.sim.reward import TERMS
from qrkit.sim.sensors import stack_lookback
from qrkit.sim.world import World

# What `EpisodeLog.transitions` needs; reading only these skips decoding the rest.
TRANSITION_TOPICS = (msg.IMAGE, msg.SCAN, msg.STEP)
MAX_EPISODE_BYTES = 1 << 29
"""The largest episode file read (512 MiB; a Table III episode is a few MB): a bound before allocating."""


class LogError(QrkitError):
    """A log file cannot be read as a qrkit episode; the message names the file."""


@dataclass(frozen=True)
class ActionQuantileLog:
    """The agent's return distributions from /qrkit/quantiles: row k is for the state of step `step[k]`."""

    step: np.ndarray  # (T,) int64
    time_ns: np.ndarray  # (T,) int64, the sim time of that state
    taus: np.ndarray  # (N,) float32 quantile midpoints τ̂
    values: np.ndarray  # (T, A, N) float32 Z(s, a, τ̂)
    chosen: np.ndarray  # (T,) int32, the action taken


@dataclass
class EpisodeLog:
    """One episode's recorded data; arrays are indexed by step (row 0 = the state after reset).

    Topics left out by a filter have None in their fields.
    """

    path: Path
    metadata: dict[str, str]
    world: World
    config: SimConfig
    steps: np.ndarray | None = None  # (T,) uint32, from /qrkit/step
    times_ns: np.ndarray | None = None  # (T,) int64
    actions: np.ndarray | None = None  # (T,) int64, -1 in row 0
    rewards: np.ndarray | None = None  # (T,) float64
    reward_terms: dict[str, np.ndarray] | None = None  # term → (T,) float64
    terminated: np.ndarray | None = None  # (T,) bool
    truncated: np.ndarray | None = None  # (T,) bool
    outcomes: list[str] | None = None  # "" while running
    goals: np.ndarray | None = None  # (T, 2) float32
    path_lengths: np.ndarray | None = None  # (T,) float64
    frames: np.ndarray | None = None  # (T, H, W) uint8, from /camera/image
    scans: np.ndarray | None = None  # (T, beams) float32, from /scan
    poses: np.ndarray | None = None  # (T, 7) float64 x, y, z, qx, qy, qz, qw, from /odom
    twists: np.ndarray | None = None  # (T, 2) float64 v, ω, from /odom
    quantiles: ActionQuantileLog | None = None  # from /qrkit/quantiles; also None in files without it

    @property
    def episode(self) -> int:
        return int(self.metadata["episode"])

    @property
    def episode_seed(self) -> int:
        return int(self.metadata["episode_seed"])

    def transitions(self, frame_stack: int) -> Transitions:
        """Every transition of the episode, observations built exactly as `NavEnv` builds them."""
        if (self.frames is None or self.scans is None or self.goals is None or self.actions is None
                or self.rewards is None or self.terminated is None or self.truncated is None):
            raise LogError(f"{self.path}: transitions need the topics {', '.join(TRANSITION_TOPICS)}")
        stacked = self.frames[stack_indices(len(self.frames), frame_stack)]  # (T, S, H, W)
        # image and next_image are two views of one array of stacks, offset by one step.
        return Transitions(
            image=stacked[:-1],
            scan=self.scans[:-1],
            goal=self.goals[:-1],
            action=self.actions[1:],
            reward=self.rewards[1:],
            next_image=stacked[1:],
            next_scan=self.scans[1:],
            next_goal=self.goals[1:],
            terminated=self.terminated[1:],
            truncated=self.truncated[1:],
        )


@dataclass
class Transitions:
    image: np.ndarray  # (N, S, H, W) uint8
    scan: np.ndarray  # (N, beams) float32
    goal: np.ndarray  # (N, 2) float32
    action: np.ndarray  # (N,)
    reward: np.ndarray  # (N,)
    next_image: np.ndarray
    next_scan: np.ndarray
    next_goal: np.ndarray
    terminated: np.ndarray  # (N,) bool
    truncated: np.ndarray  # (N,) bool

    def __len__(self) -> int:
        return len(self.action)


def stack_indices(count: int, frame_stack: int) -> np.ndarray:
    """Frame indices of each step's stack → (count, frame_stack), oldest first.

    The env starts an episode with the first frame repeated, so indices clip at 0.
    """
    steps = np.arange(count)
    return steps[:, None] - stack_lookback(frame_stack, steps)


READ_TOPICS = (msg.STEP, msg.IMAGE, msg.SCAN, msg.ODOM, msg.QUANTILES)
"""The topics an `EpisodeLog` holds, read when no others are asked for (the rest are for other tools)."""


def read_episode(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    *,
    inside: Path | None = None,
) -> EpisodeLog:
    """Read one episode file; `topics` and the [start_ns, end_ns) window filter what is decoded.

    The file may come from a stranger: it must be a regular file (within the folder `inside`, when
    given) of at most `MAX_EPISODE_BYTES`, and anything damaged in it raises one `LogError` line.
    """
    path = Path(path)
    return parse_episode(path, read_regular(path, limit=MAX_EPISODE_BYTES, inside=inside, error=LogError),
                         topics, start_ns, end_ns)


def parse_episode(path: Path, data: bytes, topics: Iterable[str] | None = None, start_ns: int | None = None,
                  end_ns: int | None = None) -> EpisodeLog:
    """`read_episode` on `data`, the bytes of the file at `path` (which errors name)."""
    wanted = set(READ_TOPICS if topics is None else topics)
    unknown = wanted - set(msg.ALL_TOPIC_TYPES)
    if unknown:
        raise LogError(f"unknown topic {sorted(unknown)[0]!r} (known: {', '.join(msg.ALL_TOPIC_TYPES)})")
    try:
        # From memory: a damaged length in the file can then never make the mcap library allocate it.
        reader = make_reader(io.BytesIO(data))
        log = _read_context(reader, path)
        payloads = _payloads(reader, data, wanted, start_ns, end_ns)
    except DATA_ERRORS + (AttributeError,) as exc:
        if isinstance(exc, LogError):
            raise
        raise LogError(f"{path}: not a readable qrkit episode ({type(exc).__name__}: {exc})") from None
    for topic, items in payloads.items():
        too_long = msg.oversized(topic, items, log.config, log.world)
        if too_long is not None:
            raise LogError(f"{path}: {too_long}")
    try:
        _decode_columns(log, payloads)
    except DATA_ERRORS as exc:
        raise LogError(f"{path}: a message does not decode ({type(exc).__name__}: {exc})") from None
    problems = _shape_problems(log, windowed=start_ns is not None or end_ns is not None) or value_problems(
        log.config, actions=log.actions, rewards=log.rewards, goals=log.goals, scans=log.scans)
    if problems:
        raise LogError(f"{path}: {problems[0]}")
    return log


def _payloads(reader: McapReader, data: bytes, wanted: set[str], start_ns: int | None,
              end_ns: int | None) -> dict[str, list[bytes]]:
    """Each wanted topic's message payloads, in file order."""
    payloads: dict[str, list[bytes]] = {topic: [] for topic in wanted}
    summary = reader.get_summary()
    if summary is not None and summary.chunk_indexes:  # every file qrkit writes: the fast path
        topics = {channel.id: channel.topic for channel in summary.channels.values() if channel.topic in wanted}
        for channel_id, items in channel_payloads(data, summary.chunk_indexes, set(topics), start_ns, end_ns).items():
            payloads[topics[channel_id]] += items
        return payloads
    for _, channel, message in reader.iter_messages(
        topics=sorted(wanted), starting_at=start_ns, ending_before=end_ns, log_time_order=False
    ):
        payloads[channel.topic].append(message.data)
    return payloads


def _read_context(reader: McapReader, path: Path) -> EpisodeLog:
    """The log with its metadata, config and world, and no columns yet."""
    metadata = next((m.metadata for m in reader.iter_metadata() if m.name == METADATA_NAME), None)
    if metadata is None:
        raise LogError(f"{path}: no '{METADATA_NAME}' metadata record: not a qrkit episode")
    world = next((a for a in reader.iter_attachments() if a.name == WORLD_ATTACHMENT), None)
    if world is None:
        raise LogError(f"{path}: no '{WORLD_ATTACHMENT}' attachment: not a qrkit episode")
    metadata = dict(metadata)
    for key in ("episode", "episode_seed"):
        if not metadata.get(key, "").isdigit():
            raise LogError(f"{path}: metadata {key!r} is {metadata.get(key)!r}, not a whole number")
    if "config" not in metadata:
        raise LogError(f"{path}: metadata has no 'config'")
    try:
        config = stored_sim_config(json.loads(metadata["config"]))
    except (QrkitError, ValueError, TypeError, RecursionError) as exc:
        raise LogError(f"{path}: metadata 'config' is not a valid qrkit config ({exc})") from None
    try:
        parsed = World.from_dict(json.loads(world.data))
    except (ValueError, RecursionError) as exc:
        raise LogError(f"{path}: the {WORLD_ATTACHMENT!r} attachment is not a qrkit world ({exc})") from None
    return EpisodeLog(path=path, metadata=metadata, world=parsed, config=config)


def _shape_problems(log: EpisodeLog, *, windowed: bool) -> list[str]:
    """Per-step columns of one length, numbered steps, and images and scans of the config's sizes."""
    columns = {msg.STEP: log.steps, msg.IMAGE: log.frames, msg.SCAN: log.scans, msg.ODOM: log.poses}
    lengths = {topic: len(column) for topic, column in columns.items() if column is not None}
    if len(set(lengths.values())) > 1:
        return ["per-step topics of different lengths (" +
                ", ".join(f"{topic} {count}" for topic, count in lengths.items()) + ")"]
    if log.steps is not None:
        if not windowed and not len(log.steps):
            return [f"no {msg.STEP} messages"]
        first = int(log.steps[0]) if len(log.steps) else 0
        if not np.array_equal(log.steps, first + np.arange(len(log.steps))) or (not windowed and first):
            return [f"{msg.STEP}: steps are not numbered 0, 1, 2, …"]
    camera, beams = log.config.camera, log.config.lidar.beams
    if log.frames is not None and len(log.frames) and log.frames.shape[1:] != (camera.height, camera.width):
        return [f"{msg.IMAGE}: images of {log.frames.shape[1:]} (height, width), "
                f"the config says ({camera.height}, {camera.width})"]
    if log.scans is not None and len(log.scans) and log.scans.shape[1] != beams:
        return [f"{msg.SCAN}: scans of {log.scans.shape[1]} beams, the config says {beams}"]
    if log.quantiles is not None and log.steps is not None and not windowed \
            and len(log.quantiles.step) != len(log.steps) - 1:
        return [f"{msg.QUANTILES}: {len(log.quantiles.step)} estimates for {len(log.steps) - 1} steps"]
    return []


def _decode_columns(log: EpisodeLog, payloads: dict[str, list[bytes]]) -> None:
    if msg.STEP in payloads:
        step = msg.decode(msg.STEP, payloads[msg.STEP])
        log.steps = step["step"]
        log.times_ns = step["time_ns"]
        log.actions = step["action"].astype(np.int64)
        log.rewards = step["reward"]
        log.reward_terms = {name: step[f"reward_{name}"] for name in TERMS}
        log.terminated = step["terminated"]
        log.truncated = step["truncated"]
        log.outcomes = step["outcome"]
        log.goals = np.stack([step["goal_distance"], step["goal_angle"]], axis=1)
        log.path_lengths = step["path_length"]
    if msg.IMAGE in payloads:
        image = msg.decode(msg.IMAGE, payloads[msg.IMAGE])
        if len(image["data"]):
            log.frames = image["data"].reshape(len(image["data"]), int(image["height"][0]), int(image["width"][0]))
        else:
            log.frames = np.zeros((0, 0, 0), np.uint8)
    if msg.SCAN in payloads:
        log.scans = msg.decode(msg.SCAN, payloads[msg.SCAN])["ranges"]
    if msg.ODOM in payloads:
        odom = msg.decode(msg.ODOM, payloads[msg.ODOM])
        log.poses = odom["pose"]
        log.twists = odom["twist"][:, [0, 5]]  # linear.x, angular.z
    if payloads.get(msg.QUANTILES):
        log.quantiles = _quantile_log(msg.decode(msg.QUANTILES, payloads[msg.QUANTILES]))


def _quantile_log(columns: dict) -> ActionQuantileLog:
    problems = msg.quantile_layout_problems(columns)
    if problems:
        raise ValueError(problems[0])
    actions, quantiles = int(columns["actions"][0]), int(columns["quantiles"][0])
    return ActionQuantileLog(
        step=columns["step"].astype(np.int64),
        time_ns=columns["time_ns"],
        taus=columns["taus"][0],
        values=columns["values"].reshape(-1, actions, quantiles),
        chosen=columns["chosen"],
    )

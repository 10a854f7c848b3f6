"""The arithmetic of `qrkit import`: a ROS bag's streams sampled at the task's control period.

Functions of numpy arrays (and OpenCV for images), each tested on its own: scans resampled to the
task's beams with the nearest-obstacle distance and the body check, commands averaged over each
control period and mapped to the nearest action of the table, poses interpolated, the split into
episodes and each episode's step records with Table II's reward (by `qrkit.sim.reward`), and images
turned into the task camera's gray frames. Every value here may come from a stranger's bag: sizes
are checked before anything is allocated, and what is wrong is one `BagImportError` line.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from qrkit.config import CameraConfig, LidarConfig, RobotConfig, SimConfig
from qrkit.errors import QrkitError
from qrkit.sim.geometry import cos_sin, wrap_angle, wrap_angles
from qrkit.sim.records import StepRecord
from qrkit.sim.reward import TERMS, reward_terms, total_reward

MAX_BEAMS = 100_000
"""The most ranges one scan may hold (a 0.01° lidar over 360° has 36000)."""
MAX_IMAGE_SIDE = 1 << 15
MAX_IMAGE_PIXELS = 1 << 26
"""The largest image decoded (64 Mpx, an 8K frame is 33): checked before decoding, compressed ones too."""


class BagImportError(QrkitError):
    """A bag cannot be imported: unreadable, a topic missing or ambiguous, a message out of bounds."""


# -- Scans -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScanLayout:
    """Where the beams of a bag's scan (one count, first angle and increment) fall among the task's beams."""

    bins: np.ndarray
    """(n,) int64: the task beam whose bin (± half the task's beam spacing) holds each bag beam, -1 for none."""
    fill: np.ndarray
    """(beams,) int64: for a task beam whose bin holds no bag beam, the bag beam nearest its direction
    (within half the bag's increment), -1 where the bag's scan does not look."""
    outline: np.ndarray
    """(n,) float64: distance from the robot centre to the task robot's outline along each bag beam."""
    uncovered: int
    """Task beams the bag's scan does not cover (they read `range_max`)."""


def scan_layout(count: int, angle_min: float, angle_increment: float, lidar: LidarConfig,
                robot: RobotConfig) -> ScanLayout:
    """The layout of a bag scan of `count` beams from `angle_min` every `angle_increment` rad (the lidar
    is taken to sit at the robot centre, looking ahead: no tf is applied)."""
    if not 0 < count <= MAX_BEAMS:
        raise BagImportError(f"a scan of {count} ranges (at most {MAX_BEAMS}, at least 1)")
    if not (math.isfinite(angle_min) and math.isfinite(angle_increment)) or (angle_increment == 0 and count > 1):
        raise BagImportError(f"a scan whose angles are angle_min {angle_min}, angle_increment {angle_increment}")
    task = np.linspace(math.radians(lidar.angle_min_deg), math.radians(lidar.angle_max_deg), lidar.beams)
    spacing = (task[-1] - task[0]) / (lidar.beams - 1)
    raw = angle_min + angle_increment * np.arange(count)
    angles = wrap_angles(raw)  # libm's, as the simulator's: the same dataset on every CPU
    nearest = np.clip(np.rint((angles - task[0]) / spacing), -1, lidar.beams).astype(np.int64)
    inside = (nearest >= 0) & (nearest < lidar.beams)
    clipped = np.clip(nearest, 0, lidar.beams - 1)
    bins = np.where(inside & (np.abs(angles - task[clipped]) <= spacing / 2 + 1e-9), clipped, -1)
    empty = np.flatnonzero(np.bincount(bins[bins >= 0], minlength=lidar.beams) == 0)  # task beams with no bag beam
    fill = np.full(lidar.beams, -1, np.int64)
    if len(empty):  # a bag scan sparser than the task's, or not covering it: the nearest beam, if close
        order = np.argsort(angles, kind="stable")
        ordered = angles[order]
        position = np.searchsorted(ordered, task[empty])
        candidates = np.stack([(position - 1) % count, position % count])  # (2, E): the neighbours, wrapping
        gaps = np.abs(wrap_angles(ordered[candidates] - task[empty]))
        best = gaps.argmin(axis=0)
        gap = gaps[best, np.arange(len(empty))]
        covered = gap <= abs(angle_increment) / 2 + 1e-9
        fill[empty[covered]] = order[candidates[best, np.arange(len(empty))]][covered]
    with np.errstate(divide="ignore"):
        cos, sin = cos_sin(angles)
        outline = np.minimum(robot.length / 2 / np.abs(cos), robot.width / 2 / np.abs(sin))
    return ScanLayout(bins, fill, outline, int(np.count_nonzero(fill[empty] < 0)))


@dataclass(frozen=True)
class ScanReading:
    ranges: np.ndarray
    """(beams,) float32: the task's scan, in [range_min, range_max]."""
    clearance: float
    """Metres to the nearest return in the whole bag scan (inf when it saw nothing): the obstacle term's distance."""
    touching: bool
    """Whether a return lies on or inside the task robot's outline: the body touches something."""


def read_scan(ranges: np.ndarray, range_min: float, range_max: float, layout: ScanLayout,
              lidar: LidarConfig) -> ScanReading:
    """One bag scan as the task's lidar would have read it, REP 117's way: +inf (or beyond `range_max`)
    is no return, -inf is something closer than `range_min`, NaN and readings below `range_min` are
    no measurement. A task beam reads the nearest return among the bag beams of its bin."""
    r = np.asarray(ranges, np.float64)
    low = range_min if math.isfinite(range_min) and range_min >= 0 else 0.0
    high = range_max if math.isfinite(range_max) and range_max > low else math.inf
    valid = np.isfinite(r) & (r >= low) & (r <= high)
    too_close = r == -np.inf
    seen = valid | too_close
    measured = np.where(valid, r, low)  # metres to a return, where `seen`
    clearance = float(measured[seen].min()) if seen.any() else math.inf
    touching = bool((seen & (measured <= layout.outline)).any())
    values = np.where(seen, measured, lidar.range_max)
    task = np.full(lidar.beams, np.inf)
    binned = layout.bins >= 0
    np.minimum.at(task, layout.bins[binned], values[binned])
    filled = layout.fill >= 0
    task[filled] = values[layout.fill[filled]]
    task[np.isinf(task)] = lidar.range_max  # directions the bag's scan does not look in
    return ScanReading(np.clip(task, lidar.range_min, lidar.range_max).astype(np.float32), clearance, touching)


# -- Commands, poses, sampling -----------------------------------------------------------------


def latest(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """For each time in `at`, the index of the last message at or before it (-1 before the first)."""
    return np.searchsorted(times, at, side="right") - 1


def held_means(times: np.ndarray, values: np.ndarray, starts: np.ndarray, period_ns: int) -> np.ndarray:
    """(len(starts), k): the mean over [start, start + period) of `values` (N, k), each held from its
    message's time until the next message (zero before the first): a command stays in force until
    the next one arrives."""
    values = np.asarray(values, np.float64)
    if not len(values):
        return np.zeros((len(starts), values.shape[1] if values.ndim == 2 else 1))
    base = int(starts[0]) if len(starts) else 0
    at = (np.asarray(times, np.int64) - base) / 1e9  # float64 seconds from the first start
    begin = (np.asarray(starts, np.int64) - base) / 1e9
    # The integral of the held signal at each message time; anywhere else, from the last message before.
    integral = np.zeros_like(values)
    integral[1:] = np.cumsum(values[:-1] * np.diff(at)[:, None], axis=0)

    def integrate(t: np.ndarray) -> np.ndarray:
        j = np.searchsorted(at, t, side="right") - 1
        jc = np.maximum(j, 0)
        return np.where((j >= 0)[:, None], integral[jc] + values[jc] * (t - at[jc])[:, None], 0.0)

    period = period_ns / 1e9
    return (integrate(begin + period) - integrate(begin)) / period


def nearest_actions(commands: np.ndarray, actions: tuple[tuple[float, float], ...]) -> np.ndarray:
    """(K,) int64: the id of the action (v, ω) nearest each command (K, 2), Euclidean in (m/s, rad/s);
    a tie goes to the lower id."""
    table = np.asarray(actions, np.float64)
    best = np.zeros(len(commands), np.int64)
    best_distance = np.full(len(commands), np.inf)
    for k, (v, w) in enumerate(table):  # one pass per action: memory stays (K,) for any table
        distance = (commands[:, 0] - v) ** 2 + (commands[:, 1] - w) ** 2
        closer = distance < best_distance
        best[closer], best_distance[closer] = k, distance[closer]
    return best


def interpolate_poses(times: np.ndarray, poses: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(len(at), 3) poses (x, y, yaw wrapped to [-π, π]) linearly interpolated between odometry messages
    (yaw the short way round); `at` must lie within the messages' times."""
    base = int(at[0])
    t = (np.asarray(times, np.int64) - base) / 1e9
    s = (np.asarray(at, np.int64) - base) / 1e9
    yaw = np.unwrap(poses[:, 2])
    out = np.stack([np.interp(s, t, poses[:, 0]), np.interp(s, t, poses[:, 1]), np.interp(s, t, yaw)], axis=1)
    out[:, 2] = wrap_angles(out[:, 2])
    return out


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw of a quaternion, unnormalised ones too."""
    return math.atan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)


# -- Episodes ------------------------------------------------------------------------------------


def split_episodes(success: np.ndarray, collision: np.ndarray, stretch: np.ndarray,
                   max_steps: int) -> list[tuple[int, int, str]]:
    """(first state, last state, outcome) of each episode over a bag's states.

    An episode starts at a state neither at the goal nor touching anything and ends at the first
    state that is (success, collision; success wins a tie, as in the sim), after `max_steps` steps
    (timeout: the next episode starts at that state), or at the last state of its `stretch` (one goal:
    the recording ended or the goal changed; timeout too). Episodes of no step are left out.
    """
    episodes = []
    last = len(success) - 1
    k = 0
    while k <= last:
        if success[k] or collision[k]:
            k += 1
            continue
        first, j, outcome, full = k, k, "timeout", False
        while j < last and stretch[j + 1] == stretch[first]:
            j += 1
            if success[j] or collision[j]:
                outcome = "success" if success[j] else "collision"
                break
            if j - first == max_steps:
                full = True
                break
        if j > first:
            episodes.append((first, j, outcome))
        k = j if full else j + 1
    return episodes


def episode_records(states: dict, first: int, last: int, outcome: str, config: SimConfig) -> Iterator[StepRecord]:
    """The episode over states first … last as the env would have recorded it, with Table II's reward."""
    table = config.robot.actions
    twist, path_length = (0.0, 0.0), 0.0
    for step, k in enumerate(range(first, last + 1)):
        previous_twist = twist
        ended = k == last
        if step == 0:
            action, terms = -1, dict.fromkeys(TERMS, 0.0)
        else:
            action = int(states["actions"][k])
            twist = (float(table[action][0]), float(table[action][1]))
            path_length += float(np.hypot(*(states["poses"][k, :2] - states["poses"][k - 1, :2])))
            terms = reward_terms(
                config.reward,
                previous_obstacle_clearance=float(states["clearance"][k - 1]),
                obstacle_clearance=float(states["clearance"][k]),
                previous_goal_distance=float(states["distance"][k - 1]),
                goal_distance=float(states["distance"][k]),
                previous_twist=previous_twist, twist=twist,
                success=ended and outcome == "success", collision=ended and outcome == "collision")
        x, y, yaw = (float(c) for c in states["poses"][k])
        gx, gy = states["goals"][k]
        yield StepRecord(
            step=step, sim_time_ns=round(step * config.robot.control_period * 1e9),
            pose=np.array([x, y, yaw]), twist=twist, action=action, frame=states["frames"][k],
            scan=states["scans"][k],
            goal=np.array([states["distance"][k], wrap_angle(math.atan2(gy - y, gx - x) - yaw)], np.float32),
            reward=total_reward(terms), reward_terms=terms,
            terminated=ended and outcome in ("success", "collision"), truncated=ended and outcome == "timeout",
            outcome=outcome if ended else None, path_length=path_length)


def mapping_error(states: dict, episodes: list[tuple[int, int, str]], config: SimConfig) -> dict[str, float]:
    """How far the commands of the imported steps are from the actions they became."""
    taken = np.concatenate([np.arange(first + 1, last + 1) for first, last, _ in episodes])
    table = np.asarray(config.robot.actions, np.float64)
    error = np.abs(states["commands"][taken] - table[states["actions"][taken]])  # (N, 2) |Δv|, |Δω|
    return {"steps": len(taken), "mean_abs_dv": float(error[:, 0].mean()), "max_abs_dv": float(error[:, 0].max()),
            "mean_abs_dw": float(error[:, 1].mean()), "max_abs_dw": float(error[:, 1].max()),
            "within_0.01": float((error <= 0.01).all(axis=1).mean())}


# -- Images ------------------------------------------------------------------------------------

# encoding → (channels, bytes per channel, OpenCV conversion to gray)
_ENCODINGS = {
    "mono8": (1, 1, None), "8UC1": (1, 1, None), "mono16": (1, 2, None), "16UC1": (1, 2, None),
    "rgb8": (3, 1, "COLOR_RGB2GRAY"), "bgr8": (3, 1, "COLOR_BGR2GRAY"), "8UC3": (3, 1, "COLOR_BGR2GRAY"),
    "rgba8": (4, 1, "COLOR_RGBA2GRAY"), "bgra8": (4, 1, "COLOR_BGRA2GRAY"), "8UC4": (4, 1, "COLOR_BGRA2GRAY"),
    "rgb16": (3, 2, "COLOR_RGB2GRAY"), "bgr16": (3, 2, "COLOR_BGR2GRAY"),
}
IMAGE_ENCODINGS = tuple(_ENCODINGS)


def _check_size(height: int, width: int) -> None:
    if not (0 < height <= MAX_IMAGE_SIDE and 0 < width <= MAX_IMAGE_SIDE and height * width <= MAX_IMAGE_PIXELS):
        raise BagImportError(f"an image of {width}×{height} pixels (at most {MAX_IMAGE_PIXELS} pixels, "
                             f"{MAX_IMAGE_SIDE} a side)")


def raw_gray(height: int, width: int, encoding: str, big_endian: bool, step: int, data: np.ndarray) -> np.ndarray:
    """A sensor_msgs/Image as (height, width) uint8 gray; 16-bit images are scaled by 1/256."""
    import cv2

    if encoding not in _ENCODINGS:
        raise BagImportError(f"image encoding {encoding!r} is not one qrkit converts ({', '.join(_ENCODINGS)})")
    _check_size(height, width)
    channels, depth, conversion = _ENCODINGS[encoding]
    row = width * channels * depth
    data = np.asarray(data, np.uint8).reshape(-1)
    if step < row or len(data) < step * height:
        raise BagImportError(f"a {encoding} image of {width}×{height} with step {step} and {len(data)} bytes "
                             f"(a row needs {row}, the image {max(step, row) * height})")
    rows = data[:step * height].reshape(height, step)[:, :row]
    if depth == 2:
        pixels = np.ascontiguousarray(rows).view(">u2" if big_endian else "<u2")
        pixels = (pixels >> 8).astype(np.uint8)
    else:
        pixels = np.ascontiguousarray(rows)
    pixels = pixels.reshape(height, width, channels)
    return pixels[:, :, 0] if conversion is None else cv2.cvtColor(pixels, getattr(cv2, conversion))


def compressed_gray(data: np.ndarray) -> np.ndarray:
    """A sensor_msgs/CompressedImage (JPEG or PNG) as uint8 gray; its size is read from its header
    and checked before it is decoded, so a small file cannot expand into gigabytes."""
    import cv2

    data = np.asarray(data, np.uint8).reshape(-1)
    size = _compressed_size(data.tobytes()[:1 << 20])
    if size is None:
        raise BagImportError("a compressed image that is neither JPEG nor PNG (or has no size in its header)")
    _check_size(*size)
    with _native_stderr_silenced():
        image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise BagImportError("a compressed image that does not decode")
    return image


@contextlib.contextmanager
def _native_stderr_silenced() -> Iterator[None]:
    """File descriptor 2 at /dev/null: libpng and libjpeg print their own lines about a damaged image
    there, below OpenCV's logging, before OpenCV gives up (or decodes it anyway); the one line the
    user sees is ours. Python's own stderr is flushed first, so nothing of ours is lost."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _compressed_size(head: bytes) -> tuple[int, int] | None:
    """(height, width) from a PNG's IHDR or a JPEG's frame header."""
    if head.startswith(b"\x89PNG\r\n\x1a\n") and len(head) >= 24 and head[12:16] == b"IHDR":
        return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")
    if not head.startswith(b"\xff\xd8"):
        return None
    i = 2
    while i + 9 <= len(head):
        if head[i] != 0xFF:
            return None
        marker = head[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # a start of frame
            return int.from_bytes(head[i + 5:i + 7], "big"), int.from_bytes(head[i + 7:i + 9], "big")
        i += 2 + int.from_bytes(head[i + 2:i + 4], "big")
    return None


def camera_frame(gray: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """A gray image as the task camera's frame: centre-cropped to its aspect ratio, then resized
    (INTER_AREA) to camera.width × camera.height."""
    import cv2

    height, width = gray.shape
    aspect = camera.width / camera.height
    if width > height * aspect:
        keep = max(1, round(height * aspect))
        gray = gray[:, (width - keep) // 2:(width - keep) // 2 + keep]
    else:
        keep = max(1, round(width / aspect))
        gray = gray[(height - keep) // 2:(height - keep) // 2 + keep]
    return cv2.resize(np.ascontiguousarray(gray), (camera.width, camera.height), interpolation=cv2.INTER_AREA)

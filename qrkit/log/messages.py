"""qrkit's topics and their ROS 2 messages: CDR encoding of step records, and decoding back."""

from __future__ import annotations

import math

import numpy as np

from qrkit.config import LidarConfig
from qrkit.log.cdr import Field, decode_columns, encode
from qrkit.sim.records import StepRecord
from qrkit.sim.reward import TERMS

WORLD_TOPIC = "world.json"  # the attachment, named like a topic in reports
IMAGE, SCAN, ODOM, TF, TF_STATIC, CMD_VEL, STEP = (
    "/camera/image", "/scan", "/odom", "/tf", "/tf_static", "/cmd_vel", "/qrkit/step",
)
TOPIC_TYPES = {
    IMAGE: "sensor_msgs/msg/Image",
    SCAN: "sensor_msgs/msg/LaserScan",
    ODOM: "nav_msgs/msg/Odometry",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    CMD_VEL: "geometry_msgs/msg/TwistStamped",
    STEP: "qrkit_msgs/msg/Step",
}
"""The topics of every episode file, in the order they are registered."""
QUANTILES = "/qrkit/quantiles"
OPTIONAL_TOPIC_TYPES = {QUANTILES: "qrkit_msgs/msg/ActionQuantiles"}
"""Topics only some files have: the agent's return distributions, when an evaluation records them."""
ALL_TOPIC_TYPES = TOPIC_TYPES | OPTIONAL_TOPIC_TYPES
ODOM_FRAME, BASE_FRAME, CAMERA_FRAME = "odom", "base_link", "camera_link"
_ZERO_COVARIANCE = np.zeros(36)
_NO_INTENSITIES = np.zeros(0, np.float32)


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by `yaw` about z."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


# -- The flattened fields of each message type (see qrkit.log.cdr) ------------------------------

HEADER: tuple[Field, ...] = (("stamp.sec", "<i4"), ("stamp.nanosec", "<u4"), ("frame_id", "string"))
TWIST: tuple[Field, ...] = (("twist", "<f8[6]"),)  # linear xyz, angular xyz
FIELDS: dict[str, tuple[Field, ...]] = {
    "sensor_msgs/msg/Image": HEADER + (
        ("height", "<u4"), ("width", "<u4"), ("encoding", "string"), ("is_bigendian", "u1"), ("step", "<u4"),
        ("data", "seq:u1"),
    ),
    "sensor_msgs/msg/LaserScan": HEADER + (
        ("angle_min", "<f4"), ("angle_max", "<f4"), ("angle_increment", "<f4"), ("time_increment", "<f4"),
        ("scan_time", "<f4"), ("range_min", "<f4"), ("range_max", "<f4"), ("ranges", "seq:<f4"),
        ("intensities", "seq:<f4"),
    ),
    "nav_msgs/msg/Odometry": HEADER + (
        ("child_frame_id", "string"), ("pose", "<f8[7]"), ("pose_covariance", "<f8[36]"), *TWIST,
        ("twist_covariance", "<f8[36]"),
    ),
    # qrkit writes one transform per TFMessage; `decode` checks the count.
    "tf2_msgs/msg/TFMessage": (("transforms", "<u4"), *HEADER, ("child_frame_id", "string"), ("transform", "<f8[7]")),
    "geometry_msgs/msg/TwistStamped": HEADER + TWIST,
    "qrkit_msgs/msg/Step": HEADER + (
        ("episode", "<u4"), ("step", "<u4"), ("action", "<i4"), ("reward", "<f8"),
        *((f"reward_{name}", "<f8") for name in TERMS),
        ("terminated", "?"), ("truncated", "?"), ("outcome", "string"),
        ("goal_distance", "<f4"), ("goal_angle", "<f4"), ("path_length", "<f8"),
    ),
    "qrkit_msgs/msg/ActionQuantiles": HEADER + (
        ("step", "<u4"), ("actions", "<u4"), ("quantiles", "<u4"), ("taus", "seq:<f4"), ("values", "seq:<f4"),
        ("chosen", "<i4"),
    ),
}


def topic_types(quantiles: bool = False) -> dict[str, str]:
    """The topics of an episode file written with or without the quantile topic, in registration order."""
    return TOPIC_TYPES | ({QUANTILES: OPTIONAL_TOPIC_TYPES[QUANTILES]} if quantiles else {})


def quantile_midpoints(count: int) -> np.ndarray:
    """τ̂_i = (2i + 1) / (2 count), i = 0 … count-1, as float32: the levels a quantile head estimates."""
    return ((2 * np.arange(count) + 1) / (2 * count)).astype(np.float32)


def _stamp(time_ns: int) -> list[int]:
    return list(divmod(time_ns, 1_000_000_000))


def encode_image(time_ns: int, frame: np.ndarray) -> bytes:
    height, width = frame.shape
    return encode(FIELDS["sensor_msgs/msg/Image"], [
        *_stamp(time_ns), CAMERA_FRAME, height, width, "mono8", 0, width, frame.reshape(-1),
    ])


def encode_scan(time_ns: int, ranges: np.ndarray, lidar: LidarConfig, scan_time: float) -> bytes:
    angle_min, angle_max = math.radians(lidar.angle_min_deg), math.radians(lidar.angle_max_deg)
    return encode(FIELDS["sensor_msgs/msg/LaserScan"], [
        *_stamp(time_ns), BASE_FRAME,  # the lidar sits at the robot centre
        angle_min, angle_max, (angle_max - angle_min) / (lidar.beams - 1),
        0.0,  # time_increment: all beams at once
        scan_time, lidar.range_min, lidar.range_max, ranges, _NO_INTENSITIES,
    ])


def encode_odom(time_ns: int, pose: np.ndarray, twist: tuple[float, float]) -> bytes:
    x, y, yaw = (float(c) for c in pose)
    return encode(FIELDS["nav_msgs/msg/Odometry"], [
        *_stamp(time_ns), ODOM_FRAME, BASE_FRAME, (x, y, 0.0, *yaw_quaternion(yaw)), _ZERO_COVARIANCE,
        (twist[0], 0.0, 0.0, 0.0, 0.0, twist[1]), _ZERO_COVARIANCE,
    ])


def encode_transform(time_ns: int, parent: str, child: str, translation, rotation) -> bytes:
    """A TFMessage holding one transform."""
    return encode(FIELDS["tf2_msgs/msg/TFMessage"], [1, *_stamp(time_ns), parent, child, (*translation, *rotation)])


def encode_twist(time_ns: int, twist: tuple[float, float]) -> bytes:
    return encode(FIELDS["geometry_msgs/msg/TwistStamped"], [
        *_stamp(time_ns), BASE_FRAME, (twist[0], 0.0, 0.0, 0.0, 0.0, twist[1]),
    ])


def encode_step(time_ns: int, episode: int, record: StepRecord) -> bytes:
    return encode(FIELDS["qrkit_msgs/msg/Step"], [
        *_stamp(time_ns), BASE_FRAME, episode, record.step, record.action, record.reward,
        *(record.reward_terms[name] for name in TERMS), record.terminated, record.truncated,
        record.outcome or "", float(record.goal[0]), float(record.goal[1]), record.path_length,
    ])


def encode_quantiles(time_ns: int, step: int, values: np.ndarray, chosen: int) -> bytes:
    """Z(s, ·, τ̂) at state `step`: `values` is (actions, quantiles)."""
    actions, quantiles = np.shape(values)
    return encode(FIELDS["qrkit_msgs/msg/ActionQuantiles"], [
        *_stamp(time_ns), BASE_FRAME, step, actions, quantiles, quantile_midpoints(quantiles), np.ravel(values),
        chosen,
    ])


def quantile_layout_problems(columns: dict[str, np.ndarray]) -> list[str]:
    """What keeps decoded ActionQuantiles columns from being one (T, actions, quantiles) array with τ̂ as taus."""
    actions, quantiles = set(columns["actions"].tolist()), set(columns["quantiles"].tolist())
    if len(actions) > 1 or len(quantiles) > 1:
        return [f"{QUANTILES}: messages of {sorted(actions)} actions and {sorted(quantiles)} quantiles"]
    if not actions:
        return []
    (a,), (n,) = actions, quantiles
    problems = []
    if columns["values"].shape[1] != a * n:
        problems.append(f"{QUANTILES}: {columns['values'].shape[1]} values for {a} actions × {n} quantiles")
    if columns["taus"].shape[1] != n:
        problems.append(f"{QUANTILES}: {columns['taus'].shape[1]} taus for {n} quantiles")
    elif not (columns["taus"] == quantile_midpoints(n)).all():
        problems.append(f"{QUANTILES}: taus are not the quantile midpoints (2i+1)/2N for N = {n}")
    return problems


def decode(topic: str, payloads: list[bytes]) -> dict[str, np.ndarray | list[str]]:
    """All messages of one qrkit topic as columns, plus `time_ns` from the header stamps."""
    type_name = ALL_TOPIC_TYPES[topic]
    columns = decode_columns(FIELDS[type_name], payloads)
    if type_name == "tf2_msgs/msg/TFMessage" and not (columns["transforms"] == 1).all():
        raise ValueError(f"{topic}: expected one transform per message")
    if type_name == "sensor_msgs/msg/Image" and any(e != "mono8" for e in columns["encoding"]):
        raise ValueError(f"{topic}: expected mono8 images")
    columns["time_ns"] = columns["stamp.sec"].astype(np.int64) * 1_000_000_000 + columns["stamp.nanosec"]
    return columns

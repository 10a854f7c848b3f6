"""qrkit's topics and their ROS 2 messages: CDR encoding of step records, and decoding back."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from qrkit.config import MAX_ACTIONS, SIM_LIMITS, CameraConfig, LidarConfig, SimConfig
from qrkit.log.cdr import Columns, Field, decode_columns, encode
from qrkit.sim import colours
from qrkit.sim.records import StepRecord
from qrkit.sim.reward import TERMS
from qrkit.sim.world import World

FORMAT_VERSION = 2
"""The episode file layout this qrkit writes. Version 2 added /camera/camera_info, the /world markers,
the map, laser and optical frames and QoS profiles; version 1 files still read, train and verify."""
READABLE_VERSIONS = (1, 2)

PROFILE, MESSAGE_ENCODING, SCHEMA_ENCODING = "ros2", "cdr", "ros2msg"
"""The MCAP profile, message encoding and schema encoding of every qrkit file: ROS 2's."""

WORLD_TOPIC = "world.json"  # the attachment, named like a topic in reports
IMAGE, CAMERA_INFO, SCAN, ODOM, TF, TF_STATIC, CMD_VEL, STEP, WORLD = (
    "/camera/image", "/camera/camera_info", "/scan", "/odom", "/tf", "/tf_static", "/cmd_vel", "/qrkit/step",
    "/world",
)
_VERSION_1_TOPIC_TYPES = {
    IMAGE: "sensor_msgs/msg/Image",
    SCAN: "sensor_msgs/msg/LaserScan",
    ODOM: "nav_msgs/msg/Odometry",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    CMD_VEL: "geometry_msgs/msg/TwistStamped",
    STEP: "qrkit_msgs/msg/Step",
}
TOPIC_TYPES = _VERSION_1_TOPIC_TYPES | {
    CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    WORLD: "visualization_msgs/msg/MarkerArray",
}
"""The topics of every episode file this qrkit writes, in the order they are registered."""
QUANTILES = "/qrkit/quantiles"
OPTIONAL_TOPIC_TYPES = {QUANTILES: "qrkit_msgs/msg/ActionQuantiles"}
"""Topics only some files have: the agent's return distributions, when an evaluation records them."""
ALL_TOPIC_TYPES = TOPIC_TYPES | OPTIONAL_TOPIC_TYPES
LATCHED_TOPICS = (TF_STATIC, WORLD)
"""Written once at time 0 and offered transient-local, as ROS 2 latches them."""

MAP_FRAME, ODOM_FRAME, BASE_FRAME = "map", "odom", "base_link"
CAMERA_FRAME, OPTICAL_FRAME, LASER_FRAME = "camera_link", "camera_optical_frame", "laser"
STATIC_FRAMES = {
    1: ((BASE_FRAME, CAMERA_FRAME),),
    2: ((MAP_FRAME, ODOM_FRAME), (BASE_FRAME, CAMERA_FRAME), (CAMERA_FRAME, OPTICAL_FRAME), (BASE_FRAME, LASER_FRAME)),
}
"""(parent, child) of each /tf_static message, one transform each, by format version. With /tf's
odom → base_link they form one tree: map → odom → base_link → {camera_link → camera_optical_frame, laser}."""
# REP 103: an optical frame has z forward, x right and y down; from camera_link (x forward, z up).
OPTICAL_ROTATION = (-0.5, 0.5, -0.5, 0.5)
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
    "sensor_msgs/msg/CameraInfo": HEADER + (
        ("height", "<u4"), ("width", "<u4"), ("distortion_model", "string"), ("d", "seq:<f8"), ("k", "<f8[9]"),
        ("r", "<f8[9]"), ("p", "<f8[12]"), ("binning_x", "<u4"), ("binning_y", "<u4"),
        ("roi.x_offset", "<u4"), ("roi.y_offset", "<u4"), ("roi.height", "<u4"), ("roi.width", "<u4"),
        ("roi.do_rectify", "?"),
    ),
    "qrkit_msgs/msg/ActionQuantiles": HEADER + (
        ("step", "<u4"), ("actions", "<u4"), ("quantiles", "<u4"), ("taus", "seq:<f4"), ("values", "seq:<f4"),
        ("chosen", "<i4"),
    ),
}


# One visualization_msgs/msg/Marker: qrkit's markers are single shapes, so the sequences of points,
# colours and texture coordinates stay empty and are written as their counts.
MARKER: tuple[Field, ...] = HEADER + (
    ("ns", "string"), ("id", "<i4"), ("type", "<i4"), ("action", "<i4"), ("pose", "<f8[7]"), ("scale", "<f8[3]"),
    ("color", "<f4[4]"), ("lifetime.sec", "<i4"), ("lifetime.nanosec", "<u4"), ("frame_locked", "?"),
    ("points", "<u4"), ("colors", "<u4"), ("texture_resource", "string"),
    *((f"texture.{name}", kind) for name, kind in HEADER), ("texture.format", "string"), ("texture.data", "seq:u1"),
    ("uv_coordinates", "<u4"), ("text", "string"), ("mesh_resource", "string"), ("mesh_file.filename", "string"),
    ("mesh_file.data", "seq:u1"), ("mesh_use_embedded_materials", "?"),
)
CUBE, CYLINDER = 1, 3  # Marker type constants
_MARKER_BYTES = 160  # no Marker encodes in fewer bytes: bounds the count a payload can claim


def marker_array_fields(count: int) -> tuple[Field, ...]:
    """A MarkerArray of `count` markers, their fields named markers.<i>.<field>."""
    return (("markers", "<u4"),) + tuple((f"markers.{i}.{name}", kind) for i in range(count) for name, kind in MARKER)


def topic_types(quantiles: bool = False, version: int = FORMAT_VERSION) -> dict[str, str]:
    """The topics of an episode file of `version` written with or without the quantile topic, in
    registration order."""
    base = _VERSION_1_TOPIC_TYPES if version == 1 else TOPIC_TYPES
    return base | ({QUANTILES: OPTIONAL_TOPIC_TYPES[QUANTILES]} if quantiles else {})


def per_step_topics(version: int = FORMAT_VERSION) -> tuple[str, ...]:
    """Topics with one message per step plus one for the state after reset."""
    return (IMAGE, SCAN, ODOM, TF, STEP) + ((CAMERA_INFO,) if version >= 2 else ())


def quantile_midpoints(count: int) -> np.ndarray:
    """τ̂_i = (2i + 1) / (2 count), i = 0 … count-1, as float32: the levels a quantile head estimates."""
    return ((2 * np.arange(count) + 1) / (2 * count)).astype(np.float32)


def _stamp(time_ns: int) -> list[int]:
    return list(divmod(time_ns, 1_000_000_000))


def encode_image(time_ns: int, frame: np.ndarray) -> bytes:
    height, width = frame.shape
    return encode(FIELDS["sensor_msgs/msg/Image"], [
        *_stamp(time_ns), OPTICAL_FRAME, height, width, "mono8", 0, width, frame.reshape(-1),
    ])


def encode_scan(time_ns: int, ranges: np.ndarray, lidar: LidarConfig, scan_time: float) -> bytes:
    angle_min, angle_max = math.radians(lidar.angle_min_deg), math.radians(lidar.angle_max_deg)
    return encode(FIELDS["sensor_msgs/msg/LaserScan"], [
        *_stamp(time_ns), LASER_FRAME,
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


def encode_camera_info(time_ns: int, camera: CameraConfig) -> bytes:
    """The pinhole model of qrkit's renderer: square pixels, the vertical field of view, no distortion."""
    width, height = camera.width, camera.height
    focal = (height / 2) / math.tan(math.radians(camera.fov_deg) / 2)
    cx, cy = (width - 1) / 2, (height - 1) / 2  # pixel centres at whole coordinates, as OpenCV counts
    return encode(FIELDS["sensor_msgs/msg/CameraInfo"], [
        *_stamp(time_ns), OPTICAL_FRAME, height, width, "plumb_bob", np.zeros(5),
        (focal, 0.0, cx, 0.0, focal, cy, 0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        (focal, 0.0, cx, 0.0, 0.0, focal, cy, 0.0, 0.0, 0.0, 1.0, 0.0), 0, 0, 0, 0, 0, 0, False,
    ])


def encode_world(world: World, config: SimConfig) -> bytes:
    """The world as markers in the map frame: walls, cubes and the goal, and the car's body riding
    base_link (frame-locked), in the camera's colours."""
    wall_height, cube = config.world.wall_height, world.obstacle_size
    shapes = [("walls", CUBE, ((x0 + x1) / 2, (y0 + y1) / 2, wall_height / 2), (x1 - x0, y1 - y0, wall_height),
               colours.WALL_RGBA, MAP_FRAME) for x0, y0, x1, y1 in world.wall_boxes.tolist()]
    shapes += [("obstacles", CUBE, (x, y, cube / 2), (cube, cube, cube), colours.CUBE_RGBA, MAP_FRAME)
               for x, y in world.obstacles.tolist()]
    goal_height, diameter = config.world.goal_height, 2 * world.goal_radius
    shapes.append(("goal", CYLINDER, (*world.goal.tolist(), goal_height / 2), (diameter, diameter, goal_height),
                   colours.GOAL_RGBA, MAP_FRAME))
    robot = config.robot
    shapes.append(("robot", CUBE, (0.0, 0.0, robot.height / 2), (robot.length, robot.width, robot.height),
                   colours.ROBOT_RGBA[:3] + (1.0,), BASE_FRAME))
    values: list = [len(shapes)]
    for index, (namespace, kind, centre, scale, rgba, frame) in enumerate(shapes):
        values += [0, 0, frame, namespace, index, kind, 0, (*centre, 0.0, 0.0, 0.0, 1.0), scale, rgba, 0, 0,
                   frame == BASE_FRAME, 0, 0, "", 0, 0, "", "", np.zeros(0, np.uint8), 0, "", "", "",
                   np.zeros(0, np.uint8), False]
    return encode(marker_array_fields(len(shapes)), values)


def encode_transform(time_ns: int, parent: str, child: str, translation: Sequence[float],
                     rotation: Sequence[float]) -> bytes:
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


_MAX_QUANTILES = 1024  # agent.quantiles' limit (qrkit.agents.config.AGENT_LIMITS, a layer above)


def payload_bound(topic: str, config: SimConfig | None, world: World | None = None) -> int:
    """The most bytes one message of `topic` can take in a file of `config`'s task, or of any task the
    config limits allow when None (with frame ids of up to 64 bytes): decoding a longer one would cost
    memory for nothing, as no qrkit file holds one."""
    if config is None:
        limit = {name: int(value) for name, (value, _) in SIM_LIMITS.items()}
        pixels, beams, actions = limit["camera.width"] * limit["camera.height"], limit["lidar.beams"], MAX_ACTIONS
    else:
        pixels = config.camera.width * config.camera.height
        beams, actions = config.lidar.beams, len(config.robot.actions)
    fixed = {IMAGE: pixels, SCAN: 4 * beams, QUANTILES: 4 * (actions + 1) * _MAX_QUANTILES}
    if topic == WORLD:
        cubes = len(world.obstacles) if world is not None else SIM_LIMITS["world.num_obstacles"][0]
        return int(cubes + 6) * _MARKER_BYTES * 2
    return fixed.get(topic, 0) + 1024


def oversized(topic: str, payloads: list[bytes], config: SimConfig, world: World | None = None) -> str | None:
    """What is wrong when a message of `topic` is longer than `payload_bound` allows, else None."""
    bound = payload_bound(topic, config, world)
    longest = max(map(len, payloads), default=0)
    if longest <= bound:
        return None
    return f"{topic}: a message of {longest} bytes, more than any of this task's can be ({bound})"


def decode(topic: str, payloads: list[bytes]) -> Columns:
    """All messages of one qrkit topic as columns, plus `time_ns` from the header stamps."""
    type_name = ALL_TOPIC_TYPES[topic]
    columns = decode_columns(_fields(type_name, payloads), payloads)
    if type_name == "tf2_msgs/msg/TFMessage" and not (columns["transforms"] == 1).all():
        raise ValueError(f"{topic}: expected one transform per message")
    if type_name == "sensor_msgs/msg/Image" and any(e != "mono8" for e in columns["encoding"]):
        raise ValueError(f"{topic}: expected mono8 images")
    stamp = "stamp" if type_name != "visualization_msgs/msg/MarkerArray" else "markers.0.stamp"  # its first marker's
    if f"{stamp}.sec" in columns:
        columns["time_ns"] = columns[f"{stamp}.sec"].astype(np.int64) * 1_000_000_000 + columns[f"{stamp}.nanosec"]
    else:  # an empty MarkerArray has no stamp: it can only stand at time 0
        columns["time_ns"] = np.zeros(len(payloads), np.int64)
    return columns


def _fields(type_name: str, payloads: list[bytes]) -> tuple[Field, ...]:
    if type_name != "visualization_msgs/msg/MarkerArray":
        return FIELDS[type_name]
    if not payloads:
        return marker_array_fields(0)
    counts = {int.from_bytes(payload[4:8], "little") for payload in payloads}
    if len(counts) > 1:
        raise ValueError(f"{WORLD}: messages of {sorted(counts)} markers")
    (count,) = counts
    if count > max(len(payload) for payload in payloads) // _MARKER_BYTES:
        raise ValueError(f"{WORLD}: {count} markers cannot fit in the message")
    return marker_array_fields(count)

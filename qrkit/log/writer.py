"""One episode → one self-contained ROS 2 MCAP file (CDR messages, ros2msg schemas, zstd chunks)."""

from __future__ import annotations

import json
from typing import IO

import numpy as np
from mcap.writer import CompressionType, IndexType, Writer

import qrkit
from qrkit.config import SimConfig
from qrkit.log import messages as msg
from qrkit.log.messages import FORMAT_VERSION
from qrkit.log.schema import schema_text
from qrkit.sim.records import StepRecord
from qrkit.sim.world import World

METADATA_NAME = "qrkit"
WORLD_ATTACHMENT = "world.json"
IMPORTED = "imported_from"
"""Metadata key (and info.json `recording` and row key) of episodes imported from elsewhere (`qrkit import`):
no world was drawn, so they cannot be re-simulated, and a timeout may be the end of the recording."""


class EpisodeWriter:
    """Writes the step records of one episode; use as a context manager.

    Every timestamp is sim time, so one config, seed and action sequence give the same bytes. With
    `quantiles`, the file also has the /qrkit/quantiles topic, for `write_quantiles`; without, it is
    what it was before that topic existed, to the byte.
    """

    def __init__(self, stream: IO[bytes], config: SimConfig, episode: int, episode_seed: int, world: World,
                 provenance: dict[str, str], quantiles: bool = False):
        self._config = config
        self._episode = episode
        self._previous_time = 0
        # The data-section CRC lets a lone file show any flipped bit, metadata included.
        self._writer = Writer(stream, compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                              enable_data_crcs=True)
        self._writer.start(profile=msg.PROFILE, library=f"qrkit {qrkit.__version__}")
        topics = msg.topic_types(quantiles)
        schema_ids = {}
        for type_name in dict.fromkeys(topics.values()):  # named pkg/msg/Type, as rosbag2 does
            schema_ids[type_name] = self._writer.register_schema(
                name=type_name, encoding=msg.SCHEMA_ENCODING, data=schema_text(type_name).encode()
            )
        self._channels = {
            topic: self._writer.register_channel(
                topic=topic, message_encoding=msg.MESSAGE_ENCODING, schema_id=schema_ids[type_name],
                metadata={"offered_qos_profiles": _qos(topic in msg.LATCHED_TOPICS)})
            for topic, type_name in topics.items()
        }
        self._sequence = dict.fromkeys(self._channels, 0)
        self._writer.add_metadata(METADATA_NAME, {
            "format_version": str(FORMAT_VERSION),
            "config": json.dumps(config.to_dict(), sort_keys=True),
            "episode": str(episode),
            "episode_seed": str(episode_seed),
            **provenance,
        })
        self._writer.add_attachment(
            create_time=0, log_time=0, name=WORLD_ATTACHMENT, media_type="application/json",
            data=json.dumps(world.to_dict(), sort_keys=True).encode(),
        )
        still = (0.0, 0.0, 0.0, 1.0)
        static = {  # (parent, child) → (translation, rotation)
            (msg.MAP_FRAME, msg.ODOM_FRAME): ((0.0, 0.0, 0.0), still),  # sim odometry has no drift
            (msg.BASE_FRAME, msg.CAMERA_FRAME): ((config.robot.length / 2, 0.0, config.camera.mount_height), still),
            (msg.CAMERA_FRAME, msg.OPTICAL_FRAME): ((0.0, 0.0, 0.0), msg.OPTICAL_ROTATION),
            (msg.BASE_FRAME, msg.LASER_FRAME): ((0.0, 0.0, config.lidar.mount_height), still),  # at the centre
        }
        for parent, child in msg.STATIC_FRAMES[FORMAT_VERSION]:
            self._add(msg.TF_STATIC, 0, msg.encode_transform(0, parent, child, *static[parent, child]))
        self._add(msg.WORLD, 0, msg.encode_world(world, config))

    def write(self, record: StepRecord) -> None:
        t = record.sim_time_ns
        if record.step > 0:  # the command, stamped when it was issued: at the previous state
            self._add(msg.CMD_VEL, self._previous_time, msg.encode_twist(self._previous_time, record.twist))
        self._add(msg.IMAGE, t, msg.encode_image(t, record.frame))
        self._add(msg.CAMERA_INFO, t, msg.encode_camera_info(t, self._config.camera))
        self._add(msg.SCAN, t, msg.encode_scan(t, record.scan, self._config.lidar, self._config.robot.control_period))
        self._add(msg.ODOM, t, msg.encode_odom(t, record.pose, record.twist))
        pose = record.pose
        self._add(msg.TF, t, msg.encode_transform(
            t, msg.ODOM_FRAME, msg.BASE_FRAME, (float(pose[0]), float(pose[1]), 0.0), msg.yaw_quaternion(float(pose[2]))
        ))
        self._add(msg.STEP, t, msg.encode_step(t, self._episode, record))
        self._previous_time = t

    def write_quantiles(self, step: int, time_ns: int, values: np.ndarray, chosen: int) -> None:
        """The agent's Z(s, ·, τ̂) (actions, quantiles) at state `step`, stamped `time_ns` (that state's sim time).

        Written after that state's `write` and before the next one's, so log times stay in order.
        """
        self._add(msg.QUANTILES, time_ns, msg.encode_quantiles(time_ns, step, values, chosen))

    def _add(self, topic: str, time_ns: int, data: bytes) -> None:
        self._writer.add_message(self._channels[topic], log_time=time_ns, data=data, publish_time=time_ns,
                                 sequence=self._sequence[topic])
        self._sequence[topic] += 1

    def close(self) -> None:
        self._writer.finish()

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            self.close()


def _qos(latched: bool) -> str:
    """rosbag2's offered_qos_profiles (the ros2 MCAP profile requires it): reliable, keep last; latched
    topics transient-local, so a late subscriber of `ros2 bag play` still gets them."""
    forever = "\n    sec: 9223372036\n    nsec: 854775807"  # rmw's infinite duration
    return (f"- history: 1\n  depth: {1 if latched else 10}\n  reliability: 1\n  durability: {1 if latched else 2}\n"
            f"  deadline:{forever}\n  lifespan:{forever}\n  liveliness: 1\n  liveliness_lease_duration:{forever}\n"
            "  avoid_ros_namespace_conventions: false")

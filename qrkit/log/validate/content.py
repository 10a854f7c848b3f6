"""qrkit's own layout in a scanned episode file: what makes it a qrkit episode, not just an MCAP file.

Exactly the topics and schemas of its format version (`messages.topic_types`, and maybe those of
`OPTIONAL_TOPIC_TYPES`) with qrkit's schema text, CDR messages, the 'qrkit' metadata record and the
world.json attachment, every message decoding with qrkit's decoder, header stamps equal to log
times, and one message per step on each per-step topic, with steps, stamps, image sizes and scan
beams as the recorded config says; /tf_static's frames and the /world markers as the version and
world.json say; /qrkit/quantiles, when there, holds one estimate per state that has an action,
naming that action.
"""

from __future__ import annotations

import json
from collections import Counter
from typing import Any

import numpy as np
from mcap import records as rec

from qrkit.config import SimConfig, stored_sim_config
from qrkit.errors import QrkitError
from qrkit.log import messages as msg
from qrkit.log.chunks import DATA_ERRORS
from qrkit.log.messages import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING
from qrkit.log.schema import schema_text
from qrkit.log.validate.records import ChannelState, RecordScan
from qrkit.log.validate.reports import EpisodeReport
from qrkit.log.values import value_problems
from qrkit.log.writer import IMPORTED, METADATA_NAME, WORLD_ATTACHMENT
from qrkit.sim import OUTCOMES, World


def decodable(channel: rec.Channel, schema: rec.Schema | None) -> bool:
    """A qrkit topic with qrkit's schema and encoding: one whose messages qrkit's decoder reads."""
    return (
        channel.topic in msg.ALL_TOPIC_TYPES and channel.message_encoding == MESSAGE_ENCODING
        and schema is not None and schema.encoding == SCHEMA_ENCODING
        and schema.name == msg.ALL_TOPIC_TYPES[channel.topic]
    )


class ContentCheck:
    """The layout checks of one scanned file; they add to the scan's problems and fill in the report."""

    def __init__(self, scan: RecordScan, report: EpisodeReport) -> None:
        self.scan = scan
        self.report = report
        self.problem = scan.problem
        self.columns: dict[str, dict[str, Any]] = {}  # topic → decoded columns
        self.config: SimConfig | None = None
        self.world: World | None = None
        self.world_markers: bytes | None = None  # the /world payload, compared with world.json's
        self.version = _format_version(scan)

    def check_channels(self) -> None:
        if self.scan.header is not None and self.scan.header.profile != PROFILE:
            self.problem(f"profile is {self.scan.header.profile!r}, not {PROFILE!r}")
        topics: Counter = Counter()
        for channel in self.scan.channels.values():
            topic = channel.topic
            topics[topic] += 1
            if topic not in msg.ALL_TOPIC_TYPES:
                self.problem(f"unknown topic {topic!r} (qrkit writes {', '.join(msg.ALL_TOPIC_TYPES)})")
            if channel.message_encoding != MESSAGE_ENCODING:
                self.problem(f"{topic}: message encoding is {channel.message_encoding!r}, not {MESSAGE_ENCODING!r}")
            schema = self.scan.schemas.get(channel.schema_id)
            if schema is None:
                self.problem(f"{topic}: no schema" if channel.schema_id == 0 else
                             f"{topic}: schema id {channel.schema_id} is not defined")
                continue
            if schema.encoding != SCHEMA_ENCODING:
                self.problem(f"{topic}: schema encoding is {schema.encoding!r}, not {SCHEMA_ENCODING!r}")
            expected = msg.ALL_TOPIC_TYPES.get(topic)
            if expected is not None and schema.name != expected:
                self.problem(f"{topic}: foreign schema {schema.name!r} (qrkit's is {expected!r})")
            elif expected is not None and schema.data != schema_text(expected).encode():
                self.problem(f"{topic}: the {schema.name} schema text is not qrkit's definition")
        for topic, count in topics.items():
            if count > 1:
                self.problem(f"{topic}: {count} channels")
        if not self.scan.fatal:
            for topic in msg.topic_types(version=self.version):
                if topic not in topics:
                    self.problem(f"no {topic} channel")
        if self.scan.unchunked_messages:
            self.problem(f"{self.scan.unchunked_messages} messages outside chunks (no CRC protects them)")

    def check_metadata(self) -> None:
        records = [m for _, _, m in self.scan.metadata if m.name == METADATA_NAME]
        if not records:
            if not self.scan.fatal:
                self.problem(f"no {METADATA_NAME!r} metadata record: not a qrkit episode")
            return
        if len(records) > 1:
            self.problem(f"{len(records)} {METADATA_NAME!r} metadata records")
        metadata = dict(records[0].metadata)
        self.report.metadata = metadata
        version = metadata.get("format_version")
        if version not in tuple(map(str, msg.READABLE_VERSIONS)):
            self.problem(f"episode format version {version!r} (this qrkit reads "
                         f"{', '.join(map(str, msg.READABLE_VERSIONS))})")
        for key in ("episode", "episode_seed"):
            try:
                value = int(metadata[key])
            except (KeyError, ValueError):
                self.problem(f"metadata {key!r} is {metadata.get(key)!r}, not an integer")
                continue
            setattr(self.report, key, value)
        try:
            self.config = stored_sim_config(json.loads(metadata["config"]))
        except KeyError:
            self.problem("metadata has no 'config'")
        except (ValueError, QrkitError, RecursionError) as exc:
            self.problem(f"metadata 'config' is not a valid qrkit config ({str(exc)[:200]})")
        qrkit_version = metadata.get("qrkit_version")
        if qrkit_version is None:
            self.problem("metadata has no 'qrkit_version'")
        elif self.scan.header is not None and self.scan.header.library != f"qrkit {qrkit_version}":
            self.problem(f"header library is {self.scan.header.library!r}, metadata says qrkit {qrkit_version}")

    def check_attachments(self) -> None:
        worlds = [a for _, _, a in self.scan.attachments if a.name == WORLD_ATTACHMENT]
        if not worlds:
            if not self.scan.fatal:
                self.problem(f"no {WORLD_ATTACHMENT!r} attachment: not a qrkit episode")
            return
        if len(worlds) > 1:
            self.problem(f"{len(worlds)} {WORLD_ATTACHMENT!r} attachments")
        try:
            self.world = World.from_dict(json.loads(worlds[0].data))
        except (ValueError, RecursionError) as exc:
            self.problem(f"the {WORLD_ATTACHMENT!r} attachment is not a qrkit world ({type(exc).__name__}: {exc})")

    def decode_messages(self) -> None:
        """Decode every message of each qrkit topic with qrkit's decoder, and check its header."""
        for state in self.scan.states.values():
            if state.too_long:
                self.problem(f"{state.topic}: a message of {state.too_long} bytes, more than any qrkit file's can be "
                             f"({state.bound})")
            if not state.decodable or not state.payloads or state.topic in self.columns:
                continue
            topic = state.topic
            too_long = None if self.config is None else msg.oversized(topic, state.payloads, self.config, self.world)
            if too_long is not None:
                self.problem(too_long)
                state.payloads = []
                continue
            if topic == msg.CAMERA_INFO and self.config is not None:
                self._check_camera_info(state.payloads)
            try:
                columns = msg.decode(topic, state.payloads)
            except DATA_ERRORS:
                self._report_undecodable(state)
                continue
            self.columns[topic] = columns
            stamps = np.asarray(columns["time_ns"], dtype=np.int64)
            # Python ints: a damaged log time may not fit in int64.
            wrong = [i for i, (stamp, time) in enumerate(zip(stamps.tolist(), state.times)) if stamp != time]
            if wrong:
                first = wrong[0]
                self.problem(f"{topic}: {len(wrong)} of {len(stamps)} header stamps differ from the log time "
                             f"(first: {int(stamps[first])} at log time {state.times[first]})")
            frames = {msg.TF: {(msg.ODOM_FRAME, msg.BASE_FRAME)},
                      msg.TF_STATIC: set(msg.STATIC_FRAMES[self.version])}.get(topic)
            if frames is not None:
                pairs = set(zip(columns["frame_id"], columns["child_frame_id"]))
                if pairs != frames:
                    self.problem(f"{topic}: transforms {sorted(pairs)}, expected {sorted(frames)}")
            if topic == msg.WORLD:
                self.world_markers = state.payloads[0]
            state.payloads = []

    def _check_camera_info(self, payloads: list[bytes]) -> None:
        """Every message is the camera model of the config, but for its stamp (the first 12 bytes:
        the encapsulation and the stamp), which the stamp check sees."""
        assert self.config is not None
        expected = msg.encode_camera_info(0, self.config.camera)[12:]
        wrong = sum(payload[12:] != expected for payload in payloads)
        if wrong:
            self.problem(f"{msg.CAMERA_INFO}: {wrong} of {len(payloads)} messages are not the config's camera "
                         "model (size, intrinsics, frame)")

    def _report_undecodable(self, state: ChannelState) -> None:
        """Decode one message at a time to say which ones fail."""
        failures, first = 0, ""
        for payload, time_ns in zip(state.payloads, state.times):
            try:
                msg.decode(state.topic, [payload])
            except DATA_ERRORS as exc:
                failures += 1
                first = first or f"at log time {time_ns}: {exc}"
        if failures:
            self.problem(f"{state.topic}: {failures} of {len(state.payloads)} messages do not decode (first {first})")
        else:
            self.problem(f"{state.topic}: the messages decode one by one but not together (their layouts differ)")
        state.payloads = []

    def check_contents(self) -> None:
        """What a qrkit episode holds: one message per step on the per-step topics, and so on."""
        if self.scan.damaged:  # some messages are missing: counting them says nothing more
            return
        step = self.columns.get(msg.STEP)
        if step is not None:
            self._check_steps(step)
            self._check_quantiles(step)
        elif any(state.decodable and state.topic == msg.STEP and not state.count
                 for state in self.scan.states.values()):
            self.problem(f"no {msg.STEP} messages")
        if self.config is None:
            return
        if self.world is not None and self.world_markers is not None \
                and self.world_markers != msg.encode_world(self.world, self.config):
            self.problem(f"{msg.WORLD}: the markers are not those of the {WORLD_ATTACHMENT!r} world")
        if step is not None:
            self._check_timing(step, self.config)
        lidar = self._check_sizes(self.config)
        goals = None if step is None else np.stack([step["goal_distance"], step["goal_angle"]], axis=1)
        for text in value_problems(self.config, actions=None if step is None else step["action"],
                                   rewards=None if step is None else step["reward"], goals=goals,
                                   scans=None if lidar is None else np.asarray(lidar["ranges"])):
            self.problem(text)

    def _check_steps(self, step: dict[str, Any]) -> None:
        """Steps numbered from 0 in one episode that ends at its last step, and each topic's message count."""
        numbers = [int(n) for n in step["step"]]
        self.report.steps = numbers[-1]
        self.report.outcome = step["outcome"][-1] or None
        count = len(numbers)
        if numbers != list(range(count)):
            self.problem(f"{msg.STEP}: steps are not numbered 0, 1, 2, …")
        episodes = sorted({int(e) for e in step["episode"]})
        if self.report.episode is not None and episodes != [self.report.episode]:
            self.problem(f"{msg.STEP}: episode numbers {episodes}, metadata says {self.report.episode}")
        ended = np.asarray(step["terminated"], dtype=bool) | np.asarray(step["truncated"], dtype=bool)
        if not ended[-1] or step["outcome"][-1] not in OUTCOMES:
            self.problem(f"{msg.STEP}: the last step does not end the episode (outcome {step['outcome'][-1]!r})")
        if ended[:-1].any() or any(step["outcome"][:-1]):
            self.problem(f"{msg.STEP}: the episode ends before its last step")
        expected = dict.fromkeys(msg.per_step_topics(self.version), count) | {
            msg.CMD_VEL: count - 1, msg.TF_STATIC: len(msg.STATIC_FRAMES[self.version]), msg.WORLD: 1,
            msg.QUANTILES: count - 1,
        }
        for state in self.scan.states.values():
            if state.decodable and state.count != expected[state.topic]:
                self.problem(f"{state.topic}: {state.count} messages, expected {expected[state.topic]} "
                             f"for {count - 1} steps")

    def _check_timing(self, step: dict[str, Any], config: SimConfig) -> None:
        """Sim time is step × control period, and episodes stop at max_steps."""
        numbers = [int(n) for n in step["step"]]
        period, max_steps = config.robot.control_period, config.episode.max_steps
        if [int(t) for t in step["time_ns"]] != [round(k * period * 1e9) for k in numbers]:
            self.problem(f"{msg.STEP}: stamps are not step × control period ({period} s)")
        cut_short = IMPORTED in self.report.metadata  # an imported recording may end before max_steps
        if numbers[-1] > max_steps or (self.report.outcome == "timeout" and numbers[-1] != max_steps
                                       and not cut_short):
            self.problem(f"{msg.STEP}: {numbers[-1]} steps ending in {self.report.outcome!r}, "
                         f"the config says max_steps {max_steps}")

    def _check_sizes(self, config: SimConfig) -> dict[str, Any] | None:
        """Images and scans of the config's sizes; the scan columns when their ranges can be checked."""
        image, lidar = self.columns.get(msg.IMAGE), self.columns.get(msg.SCAN)
        height, width = config.camera.height, config.camera.width
        if image is not None:
            sizes = set(zip((int(h) for h in image["height"]), (int(w) for w in image["width"])))
            pixels = {len(row) for row in image["data"]}
            if sizes != {(height, width)} or pixels != {height * width}:
                self.problem(f"{msg.IMAGE}: images of {sorted(sizes)} (height, width) with {sorted(pixels)} pixels, "
                             f"the config says {height}×{width}")
        if lidar is not None:
            beams = {len(row) for row in lidar["ranges"]}
            if beams != {config.lidar.beams}:
                self.problem(f"{msg.SCAN}: scans of {sorted(beams)} beams, the config says {config.lidar.beams}")
                return None
        return lidar

    def _check_quantiles(self, step: dict[str, Any]) -> None:
        """An estimate for each state before the last, in order, over the config's actions, naming the action
        that the next /qrkit/step message took."""
        quantiles = self.columns.get(msg.QUANTILES)
        if quantiles is None:
            return
        for text in msg.quantile_layout_problems(quantiles):
            self.problem(text)
        states = len(step["step"]) - 1
        if [int(n) for n in quantiles["step"]] != list(range(states)):
            self.problem(f"{msg.QUANTILES}: steps are not numbered 0, 1, 2, …, {states - 1} "
                         f"(one estimate per state before the last)")
            return
        if [int(t) for t in quantiles["time_ns"]] != [int(t) for t in step["time_ns"][:-1]]:
            self.problem(f"{msg.QUANTILES}: stamps are not those of the {msg.STEP} messages of the same steps")
        taken = step["action"][1:]
        wrong = np.flatnonzero(quantiles["chosen"] != taken)
        if len(wrong):
            k = int(wrong[0])
            self.problem(f"{msg.QUANTILES}: {len(wrong)} of {states} chosen actions are not the action taken "
                         f"(first: step {k} chose {int(quantiles['chosen'][k])}, {msg.STEP} step {k + 1} "
                         f"has action {int(taken[k])})")
        if self.config is not None:
            actions = sorted(set(quantiles["actions"].tolist()))
            if actions != [len(self.config.robot.actions)]:
                self.problem(f"{msg.QUANTILES}: estimates for {actions} actions, "
                             f"the config has {len(self.config.robot.actions)}")


def _format_version(scan: RecordScan) -> int:
    """The file's format version from its metadata; this qrkit's own when the metadata cannot say (the
    metadata check reports why)."""
    for _, _, record in scan.metadata:
        if record.name == METADATA_NAME:
            version = dict(record.metadata).get("format_version")
            return int(version) if version in tuple(map(str, msg.READABLE_VERSIONS)) else msg.FORMAT_VERSION
    return msg.FORMAT_VERSION

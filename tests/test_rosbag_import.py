"""`qrkit import BAG`: bags written by rosbags itself (MCAP, sqlite3, ROS 1) become datasets that train.

Each bag is a synthetic drive: odometry integrated from the commands (20 Hz), a 360° scan ray-cast
against walls (10 Hz), the commands (10 Hz) and maybe a camera and a goal topic. The expected rewards
are Table II written out here from the drive's own poses and ranges, not qrkit's reward function.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import qrkit
from qrkit.config import PAPER_ACTIONS
from qrkit.interop import rosbag_steps as steps
from qrkit.log.dataset import open_dataset
from qrkit.log.validate import inspect_dataset
from qrkit.train.config import task_preset
from qrkit_cli.main import cli

pytest.importorskip("rosbags")  # the `ros` extra (in dev)
from rosbags.rosbag1 import Writer as Ros1Writer  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Ros2Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

ROS2, ROS1 = get_typestore(Stores.ROS2_JAZZY), get_typestore(Stores.ROS1_NOETIC)
SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"
T0 = 1_700_000_000 * 10**9  # the bag time of the first message (ns)
SMALL = task_preset("fast")  # the task of the fast training preset: the small world, 0.5 s steps
# (until, v, ω): the commands, each mapping to one action of Table I within 0.05
TURNS = ((5.0, 0.48, 0.02), (7.0, 0.95, 0.55), (9.0, 0.95, -0.45), (24.0, 0.52, 0.0))
TURN_ACTIONS = (6, 3, 1, 6)  # (0.5, 0), (1, 0.5), (1, -0.5), (0.5, 0)
ROOM = ((1.0, 3.4, 6.0, 3.4), (-3.0, -4.0, 18.0, -4.0), (18.0, -4.0, 18.0, 8.0), (18.0, 8.0, -3.0, 8.0),
        (-3.0, 8.0, -3.0, -4.0))  # wall segments (x0, y0, x1, y1): one along the drive, and a room
BEAMS = 360
RGB = (200, 100, 50)  # the camera's centre: gray 0.299 R + 0.587 G + 0.114 B = 124.2


def command(t: float, phases) -> tuple[float, float]:
    return next(((v, w) for end, v, w in phases if t < end - 1e-9), phases[-1][1:])


def drive(phases, seconds: float, dt: float = 0.05) -> np.ndarray:
    """Odometry (x, y, yaw) every `dt` s, the unicycle driven exactly by the commands."""
    poses = np.zeros((round(seconds / dt) + 1, 3))
    for i in range(1, len(poses)):
        x, y, yaw = poses[i - 1]
        v, w = command((i - 1) * dt, phases)
        if w == 0:
            poses[i] = (x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw)
        else:
            poses[i] = (x + v / w * (math.sin(yaw + w * dt) - math.sin(yaw)),
                        y - v / w * (math.cos(yaw + w * dt) - math.cos(yaw)), yaw + w * dt)
    return poses


def ray_cast(pose, walls) -> np.ndarray:
    """A 360° scan from `pose` (beam i at -π + i·2π/360 from the heading); nothing within 12 m is +inf."""
    x, y, yaw = pose
    angles = yaw + np.float32(-math.pi) + np.float32(2 * math.pi / BEAMS) * np.arange(BEAMS)
    dx, dy = np.cos(angles), np.sin(angles)
    ranges = np.full(BEAMS, np.inf)
    for x0, y0, x1, y1 in walls:
        ex, ey = x1 - x0, y1 - y0
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((x0 - x) * ey - (y0 - y) * ex) / den
            u = ((x0 - x) * dy - (y0 - y) * dx) / den
        hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
        ranges = np.where(hit, np.minimum(ranges, t), ranges)
    ranges[ranges > 12.0] = np.inf
    ranges[0] = np.nan  # behind: a beam that measured nothing
    return ranges.astype(np.float32)


def header(ts, ns: int, frame: str):
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    fields = ts.types["std_msgs/msg/Header"].__dataclass_fields__
    return ts.types["std_msgs/msg/Header"](**({"seq": 0} if "seq" in fields else {}), stamp=stamp, frame_id=frame)


def vector(ts, x=0.0, y=0.0, z=0.0):
    return ts.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def twist(ts, v: float, w: float):
    return ts.types["geometry_msgs/msg/Twist"](linear=vector(ts, v), angular=vector(ts, z=w))


def pose_message(ts, x: float, y: float, yaw: float):
    t = ts.types
    return t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=t["geometry_msgs/msg/Quaternion"](
                                           x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def camera_image(ts, ns: int, compressed: bool):
    """64×48 RGB: the centre 48×48 in `RGB`, 8 black columns each side (the centre crop drops them)."""
    import cv2

    pixels = np.zeros((48, 64, 3), np.uint8)
    pixels[:, 8:56] = RGB
    if compressed:
        ok, png = cv2.imencode(".png", cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR))
        return ts.types["sensor_msgs/msg/CompressedImage"](header=header(ts, ns, "camera"), format="png",
                                                           data=png.reshape(-1))
    return ts.types["sensor_msgs/msg/Image"](header=header(ts, ns, "camera"), height=48, width=64, encoding="rgb8",
                                             is_bigendian=0, step=64 * 3, data=pixels.reshape(-1))


def write_bag(path: Path, *, phases=TURNS, walls=ROOM, seconds=24.0, goals=(), image=None, ros1=False,
              storage=StoragePlugin.MCAP, leave_out=(), stamped=False, extra_scan=None) -> Path:
    """The drive as a bag: /odom, /scan, /cmd_vel (Twist, or TwistStamped), and maybe /camera ('raw' or
    'compressed') and /goal_pose ((t, x, y) each), every topic but those in `leave_out`."""
    ts = ROS1 if ros1 else ROS2
    poses = drive(phases, seconds)
    cmd_type = "geometry_msgs/msg/TwistStamped" if stamped else "geometry_msgs/msg/Twist"
    image_type = {"raw": "sensor_msgs/msg/Image", "compressed": "sensor_msgs/msg/CompressedImage"}.get(image)
    types = {"/odom": "nav_msgs/msg/Odometry", "/scan": "sensor_msgs/msg/LaserScan", "/cmd_vel": cmd_type,
             "/camera": image_type, "/goal_pose": "geometry_msgs/msg/PoseStamped" if goals else None,
             "/scan_rear": "sensor_msgs/msg/LaserScan" if extra_scan else None}
    messages = []  # (time, topic, message)
    for i, (x, y, yaw) in enumerate(poses):
        ns = T0 + i * 50_000_000
        covariance = np.zeros(36)
        t = ts.types
        messages.append((ns, "/odom", t["nav_msgs/msg/Odometry"](
            header=header(ts, ns, "odom"), child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose_message(ts, x, y, yaw), covariance=covariance),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist(ts, 0.0, 0.0), covariance=covariance))))
        if i % 2:
            continue
        ranges = ray_cast((x, y, yaw), walls)
        for topic in ("/scan", "/scan_rear") if extra_scan else ("/scan",):
            messages.append((ns, topic, t["sensor_msgs/msg/LaserScan"](
                header=header(ts, ns, "laser"), angle_min=-math.pi, angle_max=math.pi - 2 * math.pi / BEAMS,
                angle_increment=2 * math.pi / BEAMS, time_increment=0.0, scan_time=0.1, range_min=0.12,
                range_max=12.0, ranges=ranges, intensities=np.zeros(0, np.float32))))
        v, w = command(i * 0.05, phases)
        body = twist(ts, v, w)
        messages.append((ns, "/cmd_vel", t[cmd_type](header=header(ts, ns, "base_link"), twist=body)
                         if stamped else body))
        if image is not None:
            messages.append((ns, "/camera", camera_image(ts, ns, image == "compressed")))
    for seconds_in, gx, gy in goals:
        ns = T0 + round(seconds_in * 1e9)
        messages.append((ns, "/goal_pose", ts.types["geometry_msgs/msg/PoseStamped"](
            header=header(ts, ns, "odom"), pose=pose_message(ts, gx, gy, 0.0))))
    writer = Ros1Writer(path) if ros1 else Ros2Writer(path, version=9, storage_plugin=storage)
    with writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=ts)
                       for topic, msgtype in types.items() if msgtype and topic not in leave_out}
        for ns, topic, message in sorted(messages, key=lambda m: m[0]):
            if topic in connections:
                data = ts.serialize_ros1(message, types[topic]) if ros1 else ts.serialize_cdr(message, types[topic])
                writer.write(connections[topic], ns, data)
    return path


def goal_of(phases=TURNS, at_seconds: float = 21.0) -> tuple[float, float]:
    x, y, _ = drive(phases, 24.0)[round(at_seconds / 0.05)]
    return float(x), float(y)


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def one_line_error(result, *fragments: str) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error:") and "Traceback" not in result.output, result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def expected_terms(poses, scans, actions, goal, outcome) -> list[dict[str, float]]:
    """Table II for each step, from the drive's own states: the paper's task, obstacle term on entry."""
    table, distance = np.asarray(PAPER_ACTIONS), np.hypot(goal[0] - poses[:, 0], goal[1] - poses[:, 1])
    clearance = [float(np.min(s[np.isfinite(s)])) for s in scans]
    terms, previous = [], (0.0, 0.0)
    for k in range(1, len(poses)):
        v, w = table[actions[k - 1]]
        last = k == len(poses) - 1
        terms.append({
            "obstacle": -1.0 if clearance[k] < 1.5 <= clearance[k - 1] else 0.0,
            "progress": 0.1 * (distance[k - 1] - distance[k]),
            "smoothness": -0.01 * (abs(w - previous[1]) + abs(v - previous[0])),
            "goal": 20.0 if last and outcome == "success" else 0.0,
            "collision": -20.0 if last and outcome == "collision" else 0.0,
        })
        previous = (v, w)
    return terms


# -- The drive, through every format ---------------------------------------------------------------


def test_an_mcap_bag_imports_with_table_ii_rewards_and_the_nearest_actions(tmp_path):
    goal = goal_of()
    bag = write_bag(tmp_path / "drive", image="raw", goals=((0.0, *goal), (10.0, *goal)))  # re-sent: one goal
    out = tmp_path / "imported"
    result = run("import", bag, "--out", out, "--preset", "fast")
    assert result.exit_code == 0, result.output
    # After the goal, the drive goes on past it: a second episode, to the end of the bag (timeout).
    assert "2 episodes" in result.stdout and "success 1, timeout 1" in result.stdout
    assert "commands to actions: mean |Δv| 0.0" in result.stdout and "max 0.050" in result.stdout

    dataset = open_dataset(out)
    log, after = dataset.episodes()
    # The states: every 0.5 s from the first message; the episode ends at the first within 1 m of the goal.
    odometry, steps_taken = drive(TURNS, 24.0), len(log.steps) - 1
    poses = odometry[::10][: steps_taken + 1]
    distance = np.hypot(goal[0] - poses[:, 0], goal[1] - poses[:, 1])
    assert distance[-1] < 1.0 <= distance[:-1].min() and 30 < steps_taken < 45
    np.testing.assert_allclose(log.poses[:, :2], poses[:, :2], atol=1e-9)
    # Each step's action is the Table I action nearest the command held over it.
    expected_actions = [TURN_ACTIONS[next(i for i, (end, _, _) in enumerate(TURNS) if 0.5 * (k - 1) < end)]
                        for k in range(1, steps_taken + 1)]
    assert log.actions[1:].tolist() == expected_actions
    assert set(expected_actions) == {1, 3, 6}
    scans = [ray_cast(pose, ROOM) for pose in poses]
    terms = expected_terms(poses, scans, expected_actions, goal, "success")
    for name in ("obstacle", "progress", "smoothness", "goal", "collision"):
        np.testing.assert_allclose(log.reward_terms[name][1:], [t[name] for t in terms], atol=1e-12, err_msg=name)
    assert log.reward_terms["obstacle"].min() == -1.0  # the drive enters the wall's zone once
    np.testing.assert_allclose(log.rewards[1:], [sum(t.values()) for t in terms], atol=1e-12)
    assert log.outcomes[-1] == "success" and log.terminated[-1] and not log.truncated.any()
    assert after.outcomes[-1] == "timeout" and after.truncated[-1] and not after.terminated.any()
    start = (int(after.metadata["bag_time_ns"]) - T0) // 500_000_000  # the state it starts at
    assert np.hypot(*(after.poses[0, :2] - goal)) >= 1.0 > np.hypot(*(odometry[10 * (start - 1), :2] - goal))
    assert start > steps_taken and start + len(after.steps) - 1 == 48  # to the last state, 24 s in
    # The task's +90° beam is the bag's beam at +90°; the frames are the camera's centre, in gray.
    np.testing.assert_array_equal(log.scans[:, -1], np.clip([s[270] for s in scans], 0.1, 10.0).astype(np.float32))
    assert log.scans.shape == (steps_taken + 1, 180)
    assert (log.frames == round(0.299 * RGB[0] + 0.587 * RGB[1] + 0.114 * RGB[2])).all()
    assert log.frames.shape[1:] == (80, 80)

    # Marked as imported everywhere, valid for `qrkit info`, and the card says what was not recovered.
    assert dataset.info["recording"]["imported_from"] == "ROS 2 bag (MCAP) drive"
    assert dataset.rows[0]["imported_from"] == "ROS 2 bag (MCAP) drive" == log.metadata["imported_from"]
    assert dataset.info["recording"]["command_mapping"]["max_abs_dv"] == pytest.approx(0.05)
    assert len(log.world.obstacles) == 0 and np.allclose(log.world.goal, goal)
    assert inspect_dataset(out).ok, inspect_dataset(out).problems
    info = run("info", out)
    assert info.exit_code == 0 and "valid" in info.output, info.output
    card = (out / "README.md").read_text()
    assert "verify" in card and "does not apply" in card and "/goal_pose" in card
    verify = run("verify", out)
    one_line_error(verify, "imported from ROS 2 bag (MCAP) drive", "does not apply")
    lone = run("verify", out / dataset.rows[0]["file"])
    assert lone.exit_code == 1 and "does not apply" in lone.output


def test_a_sqlite3_bag_with_a_given_goal_trains_offline_and_prefills(tmp_path):
    bag = write_bag(tmp_path / "drive", image="compressed", storage=StoragePlugin.SQLITE3, stamped=True)
    out = tmp_path / "imported"
    x, y = goal_of()
    result = run("import", bag, "--out", out, "--preset", "fast", "--goal", f"{x},{y}")
    assert result.exit_code == 0, result.output
    log, *_ = open_dataset(out).episodes()
    transitions = sum(row["steps"] for row in open_dataset(out).rows)
    assert log.outcomes[-1] == "success" and (log.frames == 124).all()  # PNG: lossless
    assert log.actions[1:].tolist()[:10] == [6] * 10
    assert inspect_dataset(out).ok
    from qrkit.agents.checkpoint import load_checkpoint

    for extra in (["--offline"], []):  # from the logs alone; live, prefilled
        run_dir = tmp_path / f"run{len(extra)}"
        train = run("train", "--out", run_dir, "--preset", "fast", "--steps", "5", "--dataset", out, *extra)
        assert train.exit_code == 0, train.output
        payload = load_checkpoint(run_dir / (run_dir / "last").read_text().strip())
        assert payload["prefilled"] == transitions >= 32  # a batch of the fast preset
        assert payload["updates"] == (5 if extra else 0) and payload["step"] == 5


def test_a_ros1_bag_without_a_camera_has_zero_frames_and_says_so(tmp_path):
    x, y = goal_of()
    bag = write_bag(tmp_path / "drive.bag", ros1=True)
    out = tmp_path / "imported"
    result = run("import", bag, "--out", out, "--preset", "fast", "--goal", f"{x},{y}")
    assert result.exit_code == 0, result.output
    assert "camera-based training does not apply" in result.stdout
    log, *_ = open_dataset(out).episodes()
    assert not log.frames.any() and log.outcomes[-1] == "success"
    assert "camera-based training does not apply" in (out / "README.md").read_text()
    assert open_dataset(out).info["recording"]["image"] is None


def test_the_import_of_a_qrkit_episode_gives_back_its_actions_progress_and_frames(tmp_path):
    """A qrkit episode is a ROS 2 bag too: imported, its recorded actions, frames and scans come back, and
    the progress and smoothness terms are the sim's (the obstacle term differs: the sim counts cubes, not
    what the lidar sees)."""
    recorded = qrkit.Dataset.open(SAMPLE).where(outcome="success")[0]
    out = tmp_path / "again"
    goal = ",".join(map(str, recorded.world.goal.tolist()))
    result = run("import", recorded.path, "--out", out, "--preset", "small",
                 "--goal", goal)
    assert result.exit_code == 0, result.output
    assert "100% of" in result.stdout  # every command is exactly its action
    (log,) = open_dataset(out).episodes()
    assert log.outcomes[-1] == "success" and len(log.steps) == len(recorded.steps)
    np.testing.assert_array_equal(log.actions, recorded.actions)
    np.testing.assert_array_equal(log.frames, recorded.frames)
    np.testing.assert_array_equal(log.scans, recorded.scans)
    for name in ("progress", "smoothness", "goal"):
        np.testing.assert_allclose(log.reward_terms[name], recorded.reward_terms[name], atol=1e-12, err_msg=name)


# -- Episodes ---------------------------------------------------------------------------------------


def test_episodes_end_at_max_steps_at_a_new_goal_and_at_a_collision(tmp_path):
    task = tmp_path / "short.yaml"
    task.write_text("world: {size: 10.0, num_obstacles: 5, min_start_goal_distance: 5.0}\nepisode: {max_steps: 10}\n")
    x, y = goal_of()
    out = tmp_path / "short"
    assert run("import", write_bag(tmp_path / "a"), "--out", out, "--config", task, "--goal", f"{x},{y}").exit_code == 0
    rows, logs = open_dataset(out).rows, list(open_dataset(out).episodes())
    # 39 steps to the goal: 10 + 10 + 10 (timeouts) + 9, then the drive past the goal to the end of the bag.
    assert [(row["outcome"], row["steps"]) for row in rows[:4]] == [("timeout", 10)] * 3 + [("success", 9)]
    assert [row["outcome"] for row in rows[4:]] == ["timeout"]
    for before, after in zip(logs[:3], logs[1:4]):  # the next episode goes on from the state a timeout ended at
        np.testing.assert_array_equal(before.poses[-1], after.poses[0])
    assert inspect_dataset(out).ok

    far, near = (30.0, 30.0), goal_of(at_seconds=21.0)
    out = tmp_path / "goals"
    result = run("import", write_bag(tmp_path / "b", goals=((0.0, *far), (10.0, *near))), "--out", out,
                 "--preset", "fast")
    assert result.exit_code == 0, result.output
    rows = open_dataset(out).rows
    assert [(row["outcome"], row["steps"]) for row in rows[:1]] == [("timeout", 19)]  # states 0..19 had the far goal
    assert rows[1]["outcome"] == "success" and inspect_dataset(out).ok

    crash = ((4.6, 0.5, 0.0), (30.0, 0.0, 0.0))  # straight at a wall 2.45 m ahead, stopping against it
    out = tmp_path / "crash"
    result = run("import", write_bag(tmp_path / "c", phases=crash, walls=((2.45, -3, 2.45, 3),), seconds=12),
                 "--out", out, "--preset", "fast", "--goal", "-8,0")  # a value starting with "-" too
    assert result.exit_code == 0, result.output
    (log,) = open_dataset(out).episodes()
    assert log.outcomes[-1] == "collision" and log.reward_terms["collision"][-1] == -20.0
    assert log.poses[-2, 0] + 0.25 < 2.45 <= log.poses[-1, 0] + 0.25  # the first state with the wall at the nose
    assert "inside the task robot's outline" in result.output


def test_commands_are_held_until_the_next_and_averaged_over_each_step():
    second = 1_000_000_000
    times = np.array([0, second // 5, 2 * second])  # (1, 0) at 0 s, (0, 1) from 0.2 s, (0.5, -1) from 2 s
    values = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, -1.0]])
    means = steps.held_means(times, values, np.array([-second // 2, 0, second // 2, 7 * second // 4]), second // 2)
    np.testing.assert_allclose(means, [[0, 0], [0.4, 0.6], [0, 1], [0.25, 0.0]], atol=1e-12)  # nothing before 0 s
    # (0.25, 0) is as near (0.5, 0), id 6, as (0, 0), id 9: the lower id wins the tie.
    nearest = steps.nearest_actions(np.array([[0.26, 0.24], [0.9, -0.6], [0.25, 0.0]]), PAPER_ACTIONS)
    assert nearest.tolist() == [6, 1, 6]


def test_split_episodes_rules():
    no = np.zeros(8, bool)
    at_goal = no.copy()
    at_goal[5] = True
    assert steps.split_episodes(at_goal, no, np.zeros(8), 10) == [(0, 5, "success"), (6, 7, "timeout")]
    assert steps.split_episodes(no, no, np.zeros(8), 3) == [(0, 3, "timeout"), (3, 6, "timeout"), (6, 7, "timeout")]
    touching = no.copy()
    touching[[0, 3, 4]] = True
    assert steps.split_episodes(no, touching, np.zeros(8), 10) == [(1, 3, "collision"), (5, 7, "timeout")]
    assert steps.split_episodes(no, no, np.array([0, 0, 0, 1, 1, 2, 2, 2]), 10) == [
        (0, 2, "timeout"), (3, 4, "timeout"), (5, 7, "timeout")]


# -- Bad bags, one line each --------------------------------------------------------------------------


@pytest.mark.parametrize(("left_out", "fragments"), [
    ("/odom", ("nav_msgs/msg/Odometry", "odom role", "--topic odom=NAME")),
    ("/scan", ("sensor_msgs/msg/LaserScan", "scan role")),
    ("/cmd_vel", ("geometry_msgs/msg/Twist or geometry_msgs/msg/TwistStamped", "cmd role")),
])
def test_a_bag_missing_a_required_topic_is_one_line_naming_it(tmp_path, left_out, fragments):
    bag = write_bag(tmp_path / "bag", seconds=3, leave_out=(left_out,))
    one_line_error(run("import", bag, "--out", tmp_path / "out", "--preset", "fast", "--goal", "1,1"), *fragments)
    assert not (tmp_path / "out").exists()


def test_topics_missing_ambiguous_or_of_the_wrong_type_are_one_line(tmp_path):
    bag = write_bag(tmp_path / "bag", seconds=3, extra_scan=True)
    out = ["--out", tmp_path / "out", "--preset", "fast"]
    one_line_error(run("import", bag, *out, "--goal", "1,1"), "several scan topics (/scan, /scan_rear)",
                   "--topic scan=")
    one_line_error(run("import", bag, *out, "--topic", "scan=/scan"), "no goal", "--goal X,Y",
                   "geometry_msgs/msg/PoseStamped")
    one_line_error(run("import", bag, *out, "--goal", "1,1", "--topic", "scan=/odom"),
                   "/odom is nav_msgs/msg/Odometry", "sensor_msgs/msg/LaserScan")
    one_line_error(run("import", bag, *out, "--goal", "1,1", "--topic", "scan=/lidar"), "no topic '/lidar'")
    for option, value in (("--goal", "1;1"), ("--topic", "lidar=/scan")):  # click's usage errors
        wrong = run("import", bag, *out, "--goal", "1,1", option, value)
        assert wrong.exit_code == 2 and f"Invalid value for '{option}'" in wrong.output, wrong.output
    assert run("import", bag, *out, "--goal", "1,1", "--topic", "scan=/scan_rear").exit_code == 0
    one_line_error(run("import", bag, *out, "--goal", "1,1", "--topic", "scan=/scan"), "not empty", "--overwrite")
    assert run("import", bag, *out, "--goal", "1,1", "--topic", "scan=/scan", "--overwrite").exit_code == 0


def test_without_rosbags_the_command_names_the_extra(tmp_path, monkeypatch):
    bag = write_bag(tmp_path / "bag", seconds=3)
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # as if rosbags were not installed
    one_line_error(run("import", bag, "--out", tmp_path / "out", "--goal", "1,1"), "pip install 'qrkit[ros]'")


def test_damaged_and_oversized_bags_are_one_line(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    one_line_error(run("import", junk, "--out", tmp_path / "a", "--goal", "1,1"), "junk.mcap", "not a readable ROS bag")
    folder = tmp_path / "folder"
    folder.mkdir()
    one_line_error(run("import", folder, "--out", tmp_path / "a", "--goal", "1,1"), "metadata.yaml")
    short = write_bag(tmp_path / "short", seconds=0.3)
    one_line_error(run("import", short, "--out", tmp_path / "a", "--goal", "1,1"), "less than one control period")

    # Sizes are checked before anything is allocated: an image's pixels, a scan's ranges, a PNG's header.
    assert steps.MAX_IMAGE_PIXELS < 100000 * 100000
    with pytest.raises(steps.BagImportError, match="an image of 100000×100000"):
        steps.raw_gray(100000, 100000, "rgb8", False, 300000, np.zeros(16, np.uint8))
    with pytest.raises(steps.BagImportError, match="200000 ranges"):
        steps.scan_layout(200000, -math.pi, 1e-5, SMALL.lidar, SMALL.robot)
    with pytest.raises(steps.BagImportError, match="neither JPEG nor PNG"):
        steps.compressed_gray(np.frombuffer(b"GIF89a" + bytes(64), np.uint8))
    png = b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\x0dIHDR" + (60000).to_bytes(4, "big") * 2 + bytes(16)
    with pytest.raises(steps.BagImportError, match="60000×60000"):  # a PNG bomb is refused by its header
        steps.compressed_gray(np.frombuffer(png, np.uint8))


def _chunk(kind: bytes, data: bytes) -> bytes:
    import struct
    import zlib

    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _png(header: bytes, idat: bytes, before_idat: bytes = b"") -> bytes:
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + before_idat + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


def test_a_damaged_png_is_our_one_line_and_nothing_from_libpng(capfd):
    import struct
    import zlib

    import cv2

    image = (np.arange(64 * 64) % 251).astype(np.uint8).reshape(64, 64)
    png = cv2.imencode(".png", image)[1].tobytes()
    assert (steps.compressed_gray(np.frombuffer(png, np.uint8)) == image).all()
    body = png[png.index(b"IDAT") + 4:png.index(b"IEND") - 8]
    rows = zlib.decompress(body)
    gray8 = struct.pack(">IIBBBBB", 64, 64, 8, 0, 0, 0, 0)
    damaged = {
        "cut short": png[:len(png) // 2],
        "a flipped byte": png[:60] + bytes([png[60] ^ 0xFF]) + png[61:],
        "no IEND": png[:-12],
        "bad deflate, good CRC": _png(gray8, body[:5] + bytes([body[5] ^ 0xFF]) + body[6:]),
        "a stream ended early": _png(gray8, zlib.compress(rows[:100])),
        "more data than its size": _png(gray8, zlib.compress(rows * 2)),
        "extra compressed data": _png(gray8, body + b"junk"),
        "a row filter of 5": _png(gray8, zlib.compress(b"".join(b"\x05" + bytes(64) for _ in range(64)))),
        "RGB at one bit": _png(struct.pack(">IIBBBBB", 8, 8, 1, 2, 0, 0, 0), zlib.compress(bytes(32))),
        "a palette without PLTE": _png(struct.pack(">IIBBBBB", 8, 8, 8, 3, 0, 0, 0), zlib.compress(bytes(72))),
        "a broken ancillary chunk": _png(gray8, body, before_idat=_chunk(b"gAMA", b"\x00")),
    }
    capfd.readouterr()
    for name, data in damaged.items():
        try:
            decoded = steps.compressed_gray(np.frombuffer(data, np.uint8))
        except steps.BagImportError as exc:
            assert "\n" not in str(exc) and "does not decode" in str(exc), name
        else:  # libpng decodes some damage with a warning: then it is an image of the header's size
            assert decoded.shape == (64, 64), name
    out, err = capfd.readouterr()
    assert (out, err) == ("", ""), "libpng or OpenCV printed their own lines"


def test_every_png_layout_decodes_interlaced_included():
    import io
    import struct
    import zlib

    import cv2
    from PIL import Image

    adam7 = ((0, 8, 0, 8), (0, 8, 4, 8), (4, 8, 0, 4), (0, 4, 2, 4), (2, 4, 0, 2), (0, 2, 1, 2), (1, 2, 0, 1))

    def interlaced(image: np.ndarray) -> bytes:  # Adam7, 8-bit gray, filter 0 (neither PIL nor OpenCV writes it)
        rows = [b"\x00" + row.tobytes() for r, rs, c, cs in adam7 for row in image[r::rs, c::cs] if row.size]
        header = struct.pack(">IIBBBBB", image.shape[1], image.shape[0], 8, 0, 0, 0, 1)
        return _png(header, zlib.compress(b"".join(rows)))

    image = (np.arange(61 * 67) % 251).astype(np.uint8).reshape(61, 67)
    encoded = {name: cv2.imencode(".png", pixels)[1].tobytes() for name, pixels in [
        ("gray8", image), ("rgb8", np.dstack([image] * 3)), ("gray16", image.astype(np.uint16) * 257),
        ("rgba16", np.dstack([image] * 4).astype(np.uint16) * 257)]}
    for mode in ("P", "1", "LA"):
        stream = io.BytesIO()
        Image.fromarray(image).convert(mode).save(stream, "PNG")
        encoded[mode] = stream.getvalue()
    for size in [(61, 67), (1, 1), (3, 5)]:
        encoded[f"interlaced {size}"] = interlaced(image[:size[0], :size[1]])
    for name, png in encoded.items():
        expected = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert (steps.compressed_gray(np.frombuffer(png, np.uint8)) == expected).all(), name


def test_a_camera_image_that_claims_too_many_pixels_is_one_line(tmp_path):
    bag = write_bag(tmp_path / "bag", seconds=3, image="raw")
    # Rewrite the bag with one impossible camera frame in the middle.
    from rosbags.highlevel import AnyReader

    hostile = tmp_path / "hostile"
    with AnyReader([bag]) as reader, Ros2Writer(hostile, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {c.topic: writer.add_connection(c.topic, c.msgtype, typestore=ROS2) for c in reader.connections}
        for connection, ns, raw in reader.messages():
            if connection.topic == "/camera" and ns == T0 + 1_000_000_000:
                raw = ROS2.serialize_cdr(ROS2.types["sensor_msgs/msg/Image"](
                    header=header(ROS2, ns, "camera"), height=100000, width=100000, encoding="rgb8",
                    is_bigendian=0, step=300000, data=np.zeros(16, np.uint8)), "sensor_msgs/msg/Image")
            writer.write(connections[connection.topic], ns, raw)
    one_line_error(run("import", hostile, "--out", tmp_path / "out", "--preset", "fast", "--goal", "9,9"),
                   "/camera message at", "an image of 100000×100000")


def test_scan_resampling_fills_bins_and_leaves_what_the_bag_does_not_see():
    lidar, robot = SMALL.lidar, SMALL.robot
    # A lidar of 90° ahead, 0.5° apart: the task's beams beyond ±45° are not covered.
    layout = steps.scan_layout(181, -math.pi / 4, math.pi / 360, lidar, robot)
    assert layout.uncovered == np.count_nonzero(np.abs(np.linspace(-90, 90, 180)) > 45.25) > 80
    ranges = np.full(181, 5.0, np.float32)
    ranges[90] = 0.15  # straight ahead, inside the 0.25 m nose: touching
    ranges[10] = np.inf
    reading = steps.read_scan(ranges, 0.12, 12.0, layout, lidar)
    assert reading.touching and reading.clearance == pytest.approx(0.15)
    assert reading.ranges[0] == lidar.range_max and reading.ranges[90] == pytest.approx(0.15)
    assert (reading.ranges[60:120] <= 5.0).all()
    # A sparse lidar (every 10°): each task beam reads its nearest bag beam, within 5°.
    sparse = steps.scan_layout(36, -math.pi, math.pi / 18, lidar, robot)
    assert sparse.uncovered == 0
    reading = steps.read_scan(np.arange(36, dtype=np.float32) / 10 + 1, 0.0, 12.0, sparse, lidar)
    assert reading.ranges[90] == pytest.approx(2.8) and not reading.touching  # 0° is bag beam 18


# -- what the red team found: files rosbags must never be handed, and inputs bounded first ------------


def test_special_files_and_wrong_magic_are_refused_before_rosbags_reads(tmp_path):
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    one_line_error(run("import", fifo, "--out", tmp_path / "a", "--goal", "1,1"), "pipe.mcap: not a regular file")
    folder = write_bag(tmp_path / "folder", seconds=3)
    [inner] = folder.glob("*.mcap")
    inner.unlink()
    os.mkfifo(inner)  # a folder whose bag file blocks
    one_line_error(run("import", folder, "--out", tmp_path / "a", "--goal", "1,1"), "not a regular file")
    sparse = tmp_path / "huge.bag"  # no newline for gigabytes: rosbags' ROS 1 reader would read it whole
    with sparse.open("wb") as stream:
        stream.truncate(3 << 30)
    one_line_error(run("import", sparse, "--out", tmp_path / "a", "--goal", "1,1"), "does not start as a .bag")


def test_chunks_that_inflate_past_the_bound_are_refused_before_they_inflate(tmp_path, monkeypatch):
    from qrkit.interop import rosbag_files

    mcap = write_bag(tmp_path / "bag", seconds=6)
    ros1 = write_bag(tmp_path / "bag.bag", seconds=6, ros1=True)
    monkeypatch.setattr(rosbag_files, "MAX_CHUNK_BYTES", 1000)  # the recorded chunks are larger than this
    one_line_error(run("import", mcap, "--out", tmp_path / "a", "--goal", "1,1"), "inflates to", "at most 1000")
    one_line_error(run("import", ros1, "--out", tmp_path / "a", "--goal", "1,1"), "inflates to", "at most 1000")


def test_damaged_sqlite3_rows_and_unbounded_options_are_one_line(tmp_path):
    import sqlite3

    bag = write_bag(tmp_path / "bag", seconds=6, storage=StoragePlugin.SQLITE3)
    [database] = bag.glob("*.db3")
    with sqlite3.connect(database) as db:  # a row with no data, as a hand-edited database may hold
        db.execute("CREATE TABLE m2 AS SELECT * FROM messages")
        db.execute("DROP TABLE messages")
        db.execute("ALTER TABLE m2 RENAME TO messages")
        db.execute("UPDATE messages SET data = NULL WHERE id = (SELECT MIN(id) FROM messages)")
    one_line_error(run("import", bag, "--out", tmp_path / "a", "--goal", "1,1"), "a damaged", "message")
    good = write_bag(tmp_path / "good", seconds=6)
    one_line_error(run("import", good, "--out", tmp_path / "a", "--goal", "1e300,0"), "within ±1e+06")
    tiny = tmp_path / "tiny.yaml"
    tiny.write_text("robot: {control_period: 1.0e-10}\n")
    one_line_error(run("import", good, "--out", tmp_path / "a", "--goal", "1,1", "--config", tiny), "at least 1 ms")


def test_overwrite_never_replaces_a_readme_qrkit_import_did_not_write(tmp_path):
    good = write_bag(tmp_path / "good", seconds=6)
    recorded = tmp_path / "recorded"
    shutil.copytree(SAMPLE, recorded)  # a recorded dataset with its own README.md
    before = (recorded / "README.md").read_bytes()
    one_line_error(run("import", good, "--out", recorded, "--goal", "1,1", "--overwrite"), "not a card qrkit import")
    assert (recorded / "README.md").read_bytes() == before and (recorded / "meta" / "info.json").exists()
    (recorded / "README.md").unlink()
    (recorded / "README.md").symlink_to(tmp_path / "notes.md")
    one_line_error(run("import", good, "--out", recorded, "--goal", "1,1", "--overwrite"), "not a regular file")
    assert len(list((recorded / "data").glob("*.mcap"))) == 4  # nothing removed
    imported = tmp_path / "imported"
    assert run("import", good, "--out", imported, "--goal", "1,1").exit_code == 0
    again = run("import", good, "--out", imported, "--goal", "1,1", "--overwrite")  # its own card: replaced
    assert again.exit_code == 0, again.output

"""One episode on its world: the growing trajectory, the robot, lidar hits, camera, rewards, outcome."""

from __future__ import annotations

import numpy as np
import rerun as rr

from qrkit.config import RobotConfig, SimConfig
from qrkit.log.reader import EpisodeLog
from qrkit.sim.lidar import Lidar
from qrkit.sim.reward import TERMS
from qrkit.view import style
from qrkit.view.quantiles import draw_quantiles
from qrkit.view.runs import Run, draw_series, set_row_time, time_columns

_HEADING = 0.6  # metres: the heading arrow sticks out past the 0.25 m half-length of the car


def yaws(poses: np.ndarray) -> np.ndarray:
    """Yaw of each /odom pose (T, 7: x, y, z, qx, qy, qz, qw) about z."""
    qx, qy, qz, qw = poses[:, 3], poses[:, 4], poses[:, 5], poses[:, 6]
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def lidar_hits(pose: np.ndarray, ranges: np.ndarray, beam_angles: np.ndarray, range_max: float) -> np.ndarray:
    """World-frame points where beams hit something, (hits, 2); beams reading range_max hit nothing."""
    hit = ranges < np.float32(range_max)
    angles = pose[2] + beam_angles[hit]
    r = ranges[hit].astype(np.float64)
    return pose[:2] + np.stack([r * np.cos(angles), r * np.sin(angles)], axis=1)


def body_outline(pose: np.ndarray, robot: RobotConfig) -> np.ndarray:
    """The car's footprint at (x, y, yaw) as a closed polyline, (5, 2)."""
    hl, hw = robot.length / 2, robot.width / 2
    corners = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw], [hl, hw]])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return pose[:2] + corners @ np.array([[c, s], [-s, c]])  # rotate by yaw: rows times Rᵀ


def draw_motion(rec: rr.RecordingStream, run: Run, poses: np.ndarray, steps: np.ndarray, times_ns: np.ndarray,
                config: SimConfig, scans: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Trajectory so far, footprint and heading at every row of `poses` (T, 3: x, y, yaw), on the map
    and in the 3D scene; `scans` = (ranges (T, beams), beam angles) adds the lidar hits.

    The whole path is also logged static (thinner, under the growing trajectory, and in 3D), so every run's path shows
    on any timeline: the overview's `train_step` as well as the episodes' `step`.
    """
    base, scene = f"{run.world}/map/runs/{run.key}", f"{run.world}/scene/runs/{run.key}"
    robot, range_max = config.robot, config.lidar.range_max
    rec.log(f"{base}/path", rr.LineStrips2D([poses[:, :2]], colors=[run.colour], radii=[0.025]), static=True)
    rec.log(f"{scene}/path", rr.LineStrips3D([np.column_stack([poses[:, :2], np.full(len(poses), 0.02)])],
                                             colors=[run.colour], radii=[0.03]), static=True)
    half_sizes = [[robot.length / 2, robot.width / 2, robot.height / 2]]
    for k, pose in enumerate(poses):
        set_row_time(rec, steps[k], times_ns[k])
        rec.log(f"{base}/trajectory", rr.LineStrips2D([poses[:k + 1, :2]], colors=[run.colour], radii=[0.04]))
        rec.log(f"{base}/robot", rr.LineStrips2D([body_outline(pose, robot)], colors=[run.colour], radii=[0.03]))
        rec.log(f"{base}/heading", rr.Arrows2D(
            origins=[pose[:2]], vectors=[[_HEADING * np.cos(pose[2]), _HEADING * np.sin(pose[2])]],
            colors=[run.colour], radii=[0.03], labels=[run.label]))
        rec.log(f"{scene}/robot", rr.Boxes3D(centers=[[pose[0], pose[1], robot.height / 2]], half_sizes=half_sizes,
                                             rotation_axis_angles=[rr.RotationAxisAngle(axis=[0, 0, 1],
                                                                                        radians=float(pose[2]))],
                                             colors=[run.colour], fill_mode="solid", labels=[run.label]))
        if scans is not None:
            ranges, angles = scans
            hits = lidar_hits(pose, ranges[k], angles, range_max)
            rec.log(f"{base}/lidar", rr.Points2D(hits, colors=[(*run.colour, 170)], radii=[0.05]))
            rec.log(f"{scene}/lidar", rr.Points3D(np.column_stack([hits, np.full(len(hits),
                                                                                 config.lidar.mount_height)]),
                                                  colors=[(*run.colour, 200)], radii=[0.04]))
    rec.reset_time()


def draw_outcome(rec: rr.RecordingStream, run: Run, step: int, time_ns: int, outcome: str, text: str) -> None:
    set_row_time(rec, step, time_ns)
    rec.log(f"{run.world}/outcome/{run.key}", rr.TextLog(text, level=style.OUTCOME_LEVELS.get(outcome, "INFO")))
    rec.reset_time()


def draw_episode(rec: rr.RecordingStream, run: Run, log: EpisodeLog, config: SimConfig) -> None:
    """Everything `qrkit view` shows of one logged episode."""
    # read with recording.DRAWN_TOPICS: /odom, /scan, /camera/image and /qrkit/step are there
    assert log.poses is not None and log.scans is not None and log.frames is not None
    assert log.steps is not None and log.times_ns is not None and log.rewards is not None
    assert log.reward_terms is not None and log.goals is not None and log.outcomes is not None
    assert log.path_lengths is not None
    poses = np.concatenate([log.poses[:, :2], yaws(log.poses)[:, None]], axis=1)
    draw_motion(rec, run, poses, log.steps, log.times_ns, config, scans=(log.scans, Lidar(config.lidar).beam_angles))

    camera = f"{run.world}/camera/{run.key}"
    frames = log.frames  # (T, H, W) mono8: the grayscale frames the agent sees
    rec.log(camera, rr.Image.from_fields(format=rr.components.ImageFormat(
        width=frames.shape[2], height=frames.shape[1], color_model="L", channel_datatype="U8")), static=True)
    rec.send_columns(camera, indexes=time_columns(log.steps, log.times_ns),
                     columns=rr.Image.columns(buffer=frames.reshape(len(frames), -1)))

    for term in TERMS:
        draw_series(rec, f"{run.world}/reward/{run.key}/{term}", run.series_name(term), style.TERM_COLOURS[term],
                    log.steps, log.times_ns, log.reward_terms[term])
    draw_series(rec, f"{run.world}/return/{run.key}", run.label, run.colour, log.steps, log.times_ns,
                np.cumsum(log.rewards))
    draw_series(rec, f"{run.world}/goal_distance/{run.key}", run.label, run.colour, log.steps, log.times_ns,
                log.goals[:, 0])
    if log.quantiles is not None:  # the optional /qrkit/quantiles topic (qrkit eval --record of an agent)
        draw_quantiles(rec, run, log.quantiles, config.robot.actions)

    outcome, steps = log.outcomes[-1], int(log.steps[-1])
    draw_outcome(rec, run, steps, int(log.times_ns[-1]), outcome,
                 f"{run.label}: {outcome} after {steps} steps, return {float(np.sum(log.rewards)):.2f}, "
                 f"path {float(log.path_lengths[-1]):.2f} m (episode seed {log.episode_seed})")

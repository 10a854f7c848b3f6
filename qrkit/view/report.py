"""An eval report's paths: every policy's drive on each world, the paper's Fig. 5 in the viewer.

The report (docs/eval-report.md) holds each world and, per policy and episode, the pose after reset
and after each step, so the paths animate on the same `step` / `sim_time` timelines as logged
episodes (sim time is step × control period, as the env counts it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from qrkit.config import SimConfig, stored_sim_config
from qrkit.errors import ConfigError, QrkitError
from qrkit.eval.report import EpisodeRecord, read_report
from qrkit.numbers import is_count
from qrkit.sim import OUTCOMES
from qrkit.sim.world import World
from qrkit.view.episode import draw_motion, draw_outcome
from qrkit.view.runs import Run


@dataclass(frozen=True)
class ReportEpisode:
    policy: str
    episode: int
    seed: int
    world: World
    poses: np.ndarray  # (steps + 1, 3) x, y, yaw
    summary: str  # outcome, steps, return, path length in words
    outcome: str
    path_length: float


def report_episodes(path: Path) -> tuple[SimConfig, list[ReportEpisode]]:
    """The report's config and each (policy, episode) with its world, policies in report order."""
    report = read_report(path)
    try:
        config = stored_sim_config(report.config)
        worlds = {w.episode: w for w in report.worlds}
        episodes = []
        for name in report.names:
            for row in report.per_episode[name]:
                if row.episode not in worlds:
                    raise ValueError(f"episode {row.episode} of {name} has no world")
                entry = worlds[row.episode]
                poses = _poses(row, config.episode.max_steps, f"per_episode.{name}[{row.episode}]")
                summary = (f"{row.outcome} after {row.steps} steps, return {row.episode_return:.2f}, "
                           f"path {row.path_length:.2f} m (eval episode {row.episode})")
                try:
                    world = World.from_dict(entry.world)
                except (ConfigError, TypeError, ValueError) as exc:
                    raise ValueError(f"worlds[{row.episode}].world: {exc}") from None
                episodes.append(ReportEpisode(name, row.episode, entry.seed, world, poses, summary, row.outcome,
                                              row.path_length))
    except ConfigError as exc:
        raise QrkitError(f"{path}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise QrkitError(f"{path}: malformed eval report ({exc})") from None
    return config, episodes


def _poses(row: EpisodeRecord, max_steps: int, where: str) -> np.ndarray:
    """An episode row's poses (steps + 1, 3), checked: its outcome is one an episode has, its path holds
    steps + 1 poses, from 1 to max_steps + 1, of three finite numbers."""
    if row.outcome not in OUTCOMES:
        raise ValueError(f"{where}: outcome {row.outcome[:40]!r} is not one of {', '.join(OUTCOMES)}")
    if not is_count(row.steps) or not isinstance(row.path, list) or not 1 <= len(row.path) <= max_steps + 1:
        raise ValueError(f"{where}: not a path of 1 to {max_steps + 1} poses (the task's episode.max_steps + 1)")
    if len(row.path) != row.steps + 1:
        raise ValueError(f"{where}.path: {len(row.path)} poses for {row.steps} steps (one after reset and each step)")
    try:
        poses = np.asarray(row.path)  # the dtype numpy infers: strings, nulls and booleans are not poses
    except ValueError:  # ragged
        poses = np.empty(0, object)
    if (poses.ndim != 2 or poses.shape[1] != 3 or poses.dtype.kind not in "iuf" or not np.isfinite(poses).all()
            or any(type(x) is bool for pose in row.path for x in pose)):  # numpy turns true among floats into 1.0
        raise ValueError(f"{where}.path: poses are not (x, y, yaw) of three finite numbers")
    return poses.astype(np.float64)


def draw_report_episode(rec: rr.RecordingStream, run: Run, episode: ReportEpisode, config: SimConfig) -> None:
    steps = np.arange(len(episode.poses))
    times_ns = np.round(steps * config.robot.control_period * 1e9).astype(np.int64)
    draw_motion(rec, run, episode.poses, steps, times_ns, config)
    draw_outcome(rec, run, int(steps[-1]), int(times_ns[-1]), episode.outcome, f"{run.label}: {episode.summary}")

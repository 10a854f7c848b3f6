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
from qrkit.eval.report import read_report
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
        config = stored_sim_config(report["config"])
        worlds = {w["episode"]: w for w in report["worlds"]}
        episodes = []
        for policy in report["policies"]:
            for row in report["per_episode"][policy["name"]]:
                entry = worlds[row["episode"]]
                summary = (f"{row['outcome']} after {row['steps']} steps, return {row['return']:.2f}, "
                           f"path {row['path_length']:.2f} m (eval episode {row['episode']})")
                episodes.append(ReportEpisode(policy["name"], row["episode"], entry["seed"],
                                              World.from_dict(entry["world"]),
                                              np.asarray(row["path"], np.float64).reshape(-1, 3), summary,
                                              row["outcome"], float(row["path_length"])))
    except ConfigError as exc:
        raise QrkitError(f"{path}: {exc}") from None
    except KeyError as exc:
        raise QrkitError(f"{path}: eval report without {exc} (see docs/eval-report.md)") from None
    except (TypeError, ValueError) as exc:
        raise QrkitError(f"{path}: malformed eval report ({exc})") from None
    return config, episodes


def draw_report_episode(rec: rr.RecordingStream, run: Run, episode: ReportEpisode, config: SimConfig) -> None:
    steps = np.arange(len(episode.poses))
    times_ns = np.round(steps * config.robot.control_period * 1e9).astype(np.int64)
    draw_motion(rec, run, episode.poses, steps, times_ns, config)
    draw_outcome(rec, run, int(steps[-1]), int(times_ns[-1]), episode.outcome, f"{run.label}: {episode.summary}")

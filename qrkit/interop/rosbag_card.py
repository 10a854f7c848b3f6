"""The README.md card of an imported dataset: where each part came from, and what could not be recovered."""

from __future__ import annotations

from typing import TYPE_CHECKING

import qrkit
from qrkit.config import SimConfig
from qrkit.sim import OUTCOMES

if TYPE_CHECKING:
    from qrkit.interop.rosbag import BagImport

NO_IMAGE = ("none: every frame is zeros, so camera-based training does not apply; train from lidar and goal "
            "(`--preset fast` or `paper-lidar`, or `agent.observation: lidar`)")


def image_line(result: BagImport) -> str:
    return f"{result.image}, as 80×80 gray" if result.image else NO_IMAGE


def command_line(commands: dict[str, float]) -> str:
    """The mapping error of the commands onto the action table, in one line."""
    return (f"mean |Δv| {commands['mean_abs_dv']:.3f} m/s (max {commands['max_abs_dv']:.3f}), "
            f"mean |Δω| {commands['mean_abs_dw']:.3f} rad/s (max {commands['max_abs_dw']:.3f}); "
            f"{commands['within_0.01']:.0%} of {commands['steps']} steps within 0.01 of their action")


def card_text(result: BagImport, config: SimConfig) -> str:
    rows = result.rows
    outcomes = {name: sum(row["outcome"] == name for row in rows) for name in OUTCOMES}
    lidar, camera, reward = config.lidar, config.camera, config.reward
    period = config.robot.control_period
    lines = [
        f"# {result.root.name}",
        "",
        f"Imported by `qrkit import` (qrkit {qrkit.__version__}) from the {result.source}: "
        f"{result.seconds:.1f} s of bag time sampled every {period:g} s, {result.states} states, "
        f"{len(rows)} episodes of {sum(row['steps'] for row in rows)} steps ("
        + ", ".join(f"{name} {count}" for name, count in outcomes.items()) + "). "
        "Train from it with `qrkit train --dataset DIR` (live, prefilled) or `--offline`, on a task with the "
        "same actions, control period and sensors (info.json's config). Every row of meta/episodes.jsonl, "
        "every episode file's metadata and info.json's `recording` carry `imported_from`.",
        "",
        "## Where each part comes from",
        "",
        "| in the dataset | from the bag |",
        "|---|---|",
        f"| states | one every {period:g} s of bag time (receive times), from when every topic used has a message "
        f"(commands excepted: before the first, the robot stands) until the first sensor stops |",
        f"| pose (`/odom`, `/tf`) | {result.topics['odom']}, interpolated between messages |",
        f"| scan (`/scan`) | {result.topics['scan']}, resampled to {lidar.beams} beams over "
        f"{lidar.angle_min_deg:g}°…{lidar.angle_max_deg:g}° (each the nearest return among the bag beams within half "
        f"a beam spacing), clipped to {lidar.range_min:g}–{lidar.range_max:g} m; the lidar is taken to sit at the "
        "robot centre looking ahead (no tf is applied) |",
        f"| action (`/cmd_vel`, `/qrkit/step`) | {result.topics['cmd']}, held from each message to the next and "
        f"averaged over each step, then the nearest (v, ω) of the action table: {command_line(result.commands)} |",
        f"| camera (`/camera/image`) | {image_line(result)} |",
        f"| goal | {result.goal} (taken in the odometry's frame" + ("; each new goal starts an episode) |"
                                                                    if "goal" in result.topics else ") |"),
        f"| reward | Table II by `qrkit.sim.reward` with info.json's reward config: obstacle term from the nearest "
        f"return of the whole bag scan ({reward.obstacle_mode}, {reward.obstacle_distance:g} m), progress from the "
        f"odometry's distance to the goal, smoothness from the actions' (v, ω), +{reward.goal_reward:g} on success, "
        f"{reward.collision_penalty:g} on collision |",
        f"| outcome | success: within {reward.goal_distance:g} m of the goal; collision: a scan return on or inside "
        f"the task robot's {config.robot.length:g} m × {config.robot.width:g} m outline; timeout: "
        f"{config.episode.max_steps} steps (the next episode goes on from there), or the bag or its goal ended |",
        "| episodes | one per goal; after a success or collision the next starts at the first state neither at the "
        "goal nor touching anything |",
        "",
        "## What could not be recovered",
        "",
        "- The world. The cubes and walls are unknown: each episode's world.json holds the bag's start pose and "
        "goal, no cubes, and a square around the drive whose walls are not real. So `qrkit verify` (which "
        "re-simulates the world) does not apply, and `qrkit view` draws no obstacles.",
        "- Seeds: no world was drawn; every episode's seed is 0.",
        "- Cubes and walls cannot be told apart: every return counts for the obstacle term (as with "
        "`reward.walls_are_obstacles: true`), measured from the lidar rather than the robot's centre.",
        "- Contact: collisions are inferred from the scan and the task robot's outline, not sensed.",
        "- The dynamics: the robot moved as its own controller drove it, not as the actions would move it in the "
        "sim (see the mapping error above).",
        f"- Camera: {image_line(result)}." if not result.image else "- Camera: the bag camera's own field of view "
        f"and exposure, centre-cropped to {camera.width}×{camera.height} (the sim's is {camera.fov_deg:g}°).",
        "",
    ]
    if result.notes:
        lines += ["## Notes", "", *(f"- {note}" for note in result.notes), ""]
    return "\n".join(lines)

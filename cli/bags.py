"""`qrkit import BAG --out DIR`: a ROS bag recorded elsewhere as a qrkit dataset."""

from __future__ import annotations

import click

from qrkit.config import SimConfig

from .common import config_options

ROLES = ("scan", "odom", "cmd", "image", "goal")


def _goal(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        x, y = (float(part) for part in value.split(","))
    except ValueError:
        raise click.BadParameter(f"{value!r}: give X,Y in metres, e.g. 4.5,-2") from None
    return x, y


def _topics(ctx: click.Context, param: click.Parameter, values: tuple[str, ...]) -> dict[str, str]:
    topics: dict[str, str] = {}
    for value in values:
        role, _, name = value.partition("=")
        if role not in ROLES or not name:
            raise click.BadParameter(f"{value!r}: give ROLE=TOPIC, ROLE one of {', '.join(ROLES)}")
        if role in topics:
            raise click.BadParameter(f"{role} is named twice")
        topics[role] = name
    return topics


@click.command("import")
@click.argument("bag", type=click.Path(exists=True), metavar="BAG")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), metavar="DIR",
              help="The dataset folder to write (qrkit record's layout, plus a README.md card).")
@config_options
@click.option("--goal", callback=_goal, default=None, metavar="X,Y",
              help="The goal in the odometry's frame (m). Without it, a geometry_msgs/msg/PoseStamped topic gives "
                   "the goal, and each new goal starts a new episode.")
@click.option("--topic", "topics", multiple=True, callback=_topics, metavar="ROLE=TOPIC",
              help="Use TOPIC for ROLE (scan, odom, cmd, image, goal) where the bag has several of its type or "
                   "another name; repeatable.")
@click.option("--no-image", "no_image", is_flag=True, help="Leave the bag's camera out (the frames are zeros).")
@click.option("--overwrite", is_flag=True, help="Replace the dataset (and its card) in DIR.")
def import_command(bag: str, out: str, config: SimConfig, goal: tuple[float, float] | None, topics: dict[str, str],
                   no_image: bool, overwrite: bool) -> None:
    """Turn BAG, a ROS 2 bag (a folder with metadata.yaml, or one .mcap or .db3 file) or a ROS 1 .bag
    recorded elsewhere, into a dataset that `train --dataset` (and --offline) learns from.

    Topics are found by type: sensor_msgs/LaserScan (resampled to the task's beams and range),
    nav_msgs/Odometry (the pose), geometry_msgs/Twist or TwistStamped (each step's command, mapped to
    the nearest action of the task's table; the error is printed) and, if there is one,
    sensor_msgs/Image or CompressedImage (80x80 gray). States are taken every control period of bag
    time; Table II's reward is recomputed from the scan and the odometry. Episodes: one per goal,
    ending at success, collision, the task's max_steps or the end of the bag. DIR/README.md says what
    could not be recovered (the world: qrkit verify does not apply). Needs `pip install 'qrkit[ros]'`.

    \b
    qrkit import run1.mcap --out run1-data --preset fast --goal 4.5,-2
    qrkit import run2/ --out run2-data --preset fast --topic scan=/front/scan
    """
    from qrkit.interop.rosbag import import_bag
    from qrkit.interop.rosbag_card import command_line, image_line

    result = import_bag(bag, out, config, goal=goal, topics=topics, image=not no_image, overwrite=overwrite)
    outcomes: dict[str, int] = {}
    for row in result.rows:
        outcomes[row["outcome"]] = outcomes.get(row["outcome"], 0) + 1
    click.echo(f"{out}: {len(result.rows)} episodes, {sum(row['steps'] for row in result.rows)} steps ("
               + ", ".join(f"{name} {count}" for name, count in sorted(outcomes.items()))
               + f") from {result.seconds:.1f} s of the {result.source}, a state every "
               f"{config.robot.control_period:g} s")
    click.echo("topics: " + ", ".join(f"{role} {topic}" for role, topic in result.topics.items())
               + ("" if "goal" in result.topics else f"; goal {result.goal}"))
    click.echo(f"commands to actions: {command_line(result.commands)}")
    click.echo(f"images: {image_line(result)}")
    for note in result.notes:
        click.echo(f"note: {note}", err=True)
    click.echo(f"card: {result.card} (what could not be recovered; qrkit verify does not apply)")

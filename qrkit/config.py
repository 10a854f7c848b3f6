"""One typed configuration for the simulated task: world, robot, sensors, reward and episode.

Presets are data (`PRESETS`); files are YAML or JSON. Loading is strict: an unknown key, a value of
the wrong type or an impossible value raises `ConfigError` naming the field (``world.size``), so
a typo never silently falls back to a default.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn, Self

from qrkit.errors import ConfigError
from qrkit.files import read_regular
from qrkit.numbers import first_bad_number, loads, why_unreadable
from qrkit.typed import parse_dataclass, shown

# Table I of the paper: (linear m/s, angular rad/s) for actions 1..11, here ids 0..10.
PAPER_ACTIONS: tuple[tuple[float, float], ...] = (
    (1.0, -1.0), (1.0, -0.5), (1.0, 0.0), (1.0, 0.5), (1.0, 1.0),
    (0.5, -1.0), (0.5, 0.0), (0.5, 1.0),
    (0.0, -1.0), (0.0, 0.0), (0.0, 1.0),
)

# When the obstacle term of Table II is charged (see RewardConfig.obstacle_mode).
OBSTACLE_MODES = ("on_entry", "per_step")


@dataclass
class WorldConfig:
    size: float = 30.0
    """Side of the square map in metres (paper: 30 m × 30 m), bounded by walls."""
    num_obstacles: int = 40
    """Number of cube obstacles (the paper does not say; 40 covers ~4.5 % of the floor)."""
    obstacle_size: float = 1.0
    """Side of each cube obstacle in metres (paper: 1 m)."""
    goal_radius: float = 0.5
    """Radius of the goal cylinder in metres (paper: 0.5 m)."""
    goal_height: float = 1.0
    """Height of the goal cylinder in metres."""
    min_start_goal_distance: float = 20.0
    """Smallest straight-line start–goal distance in metres (paper: not less than 20 m)."""
    spawn_margin: float = 1.0
    """Start and goal keep at least this distance from the walls, in metres."""
    clearance: float = 1.0
    """Cubes keep at least this gap (surface to point) from the start and from the goal rim."""
    wall_height: float = 1.0
    """Height of the boundary walls in metres."""
    wall_thickness: float = 0.2
    """Thickness of the boundary walls in metres (they stand outside the map square)."""


@dataclass
class RobotConfig:
    length: float = 0.5
    """Car body length in metres (x, forward)."""
    width: float = 0.4
    """Car body width in metres."""
    height: float = 0.3
    """Car body height in metres."""
    control_period: float = 0.5
    """Seconds each action is held. 113 rounds of ≥ 20 m in 6000 steps at ≤ 1 m/s needs ≥ 0.38 s."""
    actions: tuple[tuple[float, float], ...] = PAPER_ACTIONS
    """The discrete action table as (v m/s, ω rad/s) pairs (paper: Table I)."""
    collision_step: float = 0.05
    """Collisions are checked at sub-poses at most this far apart (m) along each arc."""


@dataclass
class CameraConfig:
    width: int = 80
    """Image width in pixels (paper: 80)."""
    height: int = 80
    """Image height in pixels (paper: 80)."""
    frame_stack: int = 4
    """Number of most recent frames in the observation (paper: 4)."""
    fov_deg: float = 90.0
    """Vertical field of view in degrees (square images: horizontal too)."""
    mount_height: float = 0.4
    """Camera height above the floor in metres; it looks straight ahead from the car's nose."""
    near: float = 0.05
    """Near clipping plane in metres."""
    far: float = 45.0
    """Far clipping plane in metres; farther geometry shows as background. 45 m covers the paper's 30 m world
    (a 42 m diagonal), as its image "can distinguish the target point": at 15 m, as first read, the goal (at
    least 20 m away) was out of sight at every reset (docs/paper-mapping.md, "The camera + lidar network")."""


@dataclass
class LidarConfig:
    beams: int = 180
    """Number of beams spread evenly over [angle_min, angle_max], both ends included."""
    angle_min_deg: float = -90.0
    """First beam angle in degrees, counter-clockwise from straight ahead (paper: -90)."""
    angle_max_deg: float = 90.0
    """Last beam angle in degrees (paper: 90)."""
    range_min: float = 0.1
    """Minimum range in metres (paper: 0.1 m)."""
    range_max: float = 10.0
    """Maximum range in metres (paper: 10 m); beams that hit nothing read this value."""
    mount_height: float = 0.2
    """Scan plane height above the floor in metres (below every obstacle's top)."""


@dataclass
class RewardConfig:
    obstacle_distance: float = 1.5
    """The obstacle term applies while the robot centre is within this distance of a surface."""
    obstacle_penalty: float = -1.0
    """The obstacle term's reward (paper: -1), charged as `obstacle_mode` says."""
    obstacle_mode: str = "on_entry"
    """When the obstacle penalty is charged: 'on_entry', on the step that enters the
    `obstacle_distance` zone from outside it (the paper's "enter within 1.5 m"), or 'per_step', on
    every step spent inside it."""
    walls_are_obstacles: bool = False
    """Whether walls count for the obstacle term (the paper's obstacles are the cubes)."""
    progress_scale: float = 0.1
    """Progress term: scale × (d_{t-1} - d_t) (paper: 0.1, covering "closer" and "away")."""
    smoothness_scale: float = 0.01
    """Smoothness term: -scale × (|ω_t - ω_{t-1}| + |v_t - v_{t-1}|) (paper: 0.01)."""
    goal_distance: float = 1.0
    """Success when the robot centre is within this distance of the goal centre (paper: 1 m)."""
    goal_reward: float = 20.0
    """Reward on success (paper: +20)."""
    collision_penalty: float = -20.0
    """Reward on collision, which ends the episode (the paper does not say)."""


@dataclass
class EpisodeConfig:
    max_steps: int = 400
    """Steps before an episode is truncated (the paper does not say)."""


class ConfigData:
    """Plain-data round trip shared by the top-level configs (they define `validate`)."""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))  # type: ignore[call-overload]  # subclasses are dataclasses

    @classmethod
    def from_dict(cls, data: Any) -> Self:
        """Strictly parse nested data, then validate; raises `ConfigError` naming the offending field."""
        return parse_dataclass(cls, data).validate()


@dataclass
class SimConfig(ConfigData):
    world: WorldConfig = field(default_factory=WorldConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)

    def validate(self) -> SimConfig:
        """Raise `ConfigError` naming the first impossible value; return self for chaining."""
        w, r, c, lidar, rw = self.world, self.robot, self.camera, self.lidar, self.reward
        checks = [
            ("world.size", w.size > 0, "must be > 0"),
            ("world.num_obstacles", w.num_obstacles >= 0, "must be >= 0"),
            ("world.obstacle_size", w.obstacle_size > 0, "must be > 0"),
            ("world.goal_radius", w.goal_radius > 0, "must be > 0"),
            ("world.goal_height", w.goal_height > 0, "must be > 0"),
            ("world.min_start_goal_distance", w.min_start_goal_distance >= 0, "must be >= 0"),
            ("world.spawn_margin", 0 <= w.spawn_margin < w.size / 2, "must be >= 0 and < world.size / 2"),
            ("world.clearance", w.clearance >= 0.5 * math.hypot(r.length, r.width),
             "must be >= the robot's half-diagonal, so the start pose is clear of cubes"),
            ("world.wall_height", w.wall_height > 0, "must be > 0"),
            ("world.wall_thickness", w.wall_thickness > 0, "must be > 0"),
            ("robot.length", r.length > 0, "must be > 0"),
            ("robot.width", r.width > 0, "must be > 0"),
            ("robot.height", r.height > 0, "must be > 0"),
            ("robot.control_period", r.control_period > 0, "must be > 0"),
            ("robot.actions", len(r.actions) > 0, "must list at least one (v, w) pair"),
            ("robot.collision_step", r.collision_step > 0, "must be > 0"),
            ("camera.width", c.width > 0, "must be > 0"),
            ("camera.height", c.height > 0, "must be > 0"),
            ("camera.frame_stack", c.frame_stack >= 1, "must be >= 1"),
            ("camera.fov_deg", 0 < c.fov_deg < 180, "must be in (0, 180)"),
            ("camera.mount_height", c.mount_height > 0, "must be > 0"),
            ("camera.near", 0 < c.near < c.far, "must be > 0 and < camera.far"),
            ("lidar.beams", lidar.beams >= 2, "must be >= 2"),
            ("lidar.angle_max_deg", -180 <= lidar.angle_min_deg < lidar.angle_max_deg <= 180,
             "must be > lidar.angle_min_deg, both within [-180, 180]"),
            ("lidar.range_min", 0 <= lidar.range_min < lidar.range_max, "must be >= 0 and < lidar.range_max"),
            ("lidar.mount_height", 0 < lidar.mount_height < min(w.obstacle_size, w.wall_height, w.goal_height),
             "must be > 0 and below the tops of cubes, walls and goal"),
            ("reward.obstacle_distance", rw.obstacle_distance >= 0, "must be >= 0"),
            ("reward.obstacle_mode", rw.obstacle_mode in OBSTACLE_MODES, f"must be one of {', '.join(OBSTACLE_MODES)}"),
            ("reward.goal_distance", rw.goal_distance > 0, "must be > 0"),
            ("episode.max_steps", self.episode.max_steps >= 1, "must be >= 1"),
        ]
        for name, ok, message in checks:
            if not ok:
                raise ConfigError(f"{name}: {message}, got {shown(_get(self, name))}")
        check_limits(self, SIM_LIMITS)
        if len(r.actions) > MAX_ACTIONS:
            raise ConfigError(f"robot.actions: at most {MAX_ACTIONS} actions (a discrete head, not a grid), "
                              f"got {len(r.actions)}")
        for i, pair in enumerate(r.actions):
            if len(pair) != 2 or not all(math.isfinite(x) for x in pair):
                raise ConfigError(f"robot.actions[{i}]: must be a finite (v, w) pair, got {shown(pair)}")
        check_numbers(self)
        return self



# Upper bounds on what is allocated or simulated, each with its reason: a config may come from a
# stranger, and 10^8 lidar beams or a 100000² camera would crash or hang long after loading.
SIM_LIMITS: dict[str, tuple[float, str]] = {
    "world.size": (1000.0, "the planner and the sim are sized for worlds up to 1 km"),
    "world.num_obstacles": (10000, "each cube is a PyBullet body"),
    "world.obstacle_size": (100.0, "a cube larger than 100 m is a wall"),
    "camera.width": (1024, "frames are stored and stacked for every step"),
    "camera.height": (1024, "frames are stored and stacked for every step"),
    "camera.frame_stack": (64, "each observation holds this many frames"),
    "camera.far": (10000.0, "a far plane beyond 10 km only loses depth precision"),
    "lidar.beams": (10000, "every step casts this many rays and logs this many ranges"),
    "lidar.range_max": (10000.0, "ranges are float32 metres"),
    "episode.max_steps": (1_000_000, "an episode file holds every step"),
}
MAX_ACTIONS = 256


def check_numbers(config: Any, prefix: str = "") -> None:
    """Raise `ConfigError` for a number that `qrkit.numbers` would refuse to read back: a config goes into every
    report, checkpoint and run folder, which must load again."""
    problem = first_bad_number(dataclasses.asdict(config))
    if problem is not None:
        raise ConfigError(f"{prefix}{problem}")


def check_limits(config: Any, limits: dict[str, tuple[float, str]], prefix: str = "") -> None:
    """Raise `ConfigError` for the first dotted field above its limit, with the limit's reason."""
    for name, (limit, reason) in limits.items():
        value = _get(config, name)
        values = value if isinstance(value, tuple) else (value,)
        if any(item > limit for item in values):
            shown = f"{limit:g}" if isinstance(limit, float) else str(limit)
            raise ConfigError(f"{prefix}{name}: at most {shown} ({reason}), got {str(value)[:40]}")


PRESETS: dict[str, dict[str, Any]] = {
    # The paper's task (Sec. IV): 30 m square, 1 m cubes, 0.5 m goal at >= 20 m.
    "paper": {},
    # A quick task for learning experiments on a CPU: same robot, sensors and reward. Its camera's far
    # plane stays at the 15 m it was first read with: the world's 14.1 m diagonal lies inside it, so a
    # farther plane draws the same pixels, and the runs committed at 15 m keep their configs.
    "small": {
        "world": {"size": 10.0, "num_obstacles": 5, "min_start_goal_distance": 5.0},
        "episode": {"max_steps": 150},
        "camera": {"far": 15.0},
    },
}


def stored_sim_config(data: Any) -> SimConfig:
    """A config that qrkit stored in full (in a log, checkpoint or report), read back as the run it
    describes behaved: a field the storing version predates takes that version's behaviour, not
    today's default (a file that a person writes keeps the defaults for what it leaves out)."""
    if isinstance(data, dict) and isinstance(data.get("reward"), dict) and "obstacle_mode" not in data["reward"]:
        # Stored before obstacle_mode existed, when the term was charged on every step in the zone.
        data = {**data, "reward": {**data["reward"], "obstacle_mode": "per_step"}}
    return SimConfig.from_dict(data)


def changed_fields(a: Any, b: Any, prefix: str = "") -> list[str]:
    """The dotted paths (``config.agent.learning_rate``) where two nested mappings differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [path for key in sorted(set(a) | set(b), key=str)
                for path in changed_fields(a.get(key), b.get(key), f"{prefix}{key}.")]
    return [] if a == b else [prefix.rstrip(".")]


def preset(name: str) -> SimConfig:
    """The named preset as a validated config."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r} (choose from: {', '.join(PRESETS)})")
    return SimConfig.from_dict(copy.deepcopy(PRESETS[name]))


MAX_CONFIG_BYTES = 1 << 20
"""A config file is a few kB; a larger one is not a config (and YAML parses about 1 MB/s)."""


def read_config_data(path: str | Path) -> Any:
    """The data of a YAML (.yaml/.yml) or JSON (.json) file; errors name the file.

    The file may be a stranger's: its size is bounded, YAML aliases are refused (an alias bomb
    expands a small file into gigabytes) and nesting too deep for the parser is one line.
    """
    if not str(path):
        raise ConfigError("the config path is empty")
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".yaml", ".yml"):
        raise ConfigError(f"{path}: unknown extension {suffix!r}; use .yaml, .yml or .json")
    raw = read_regular(path, limit=MAX_CONFIG_BYTES, error=ConfigError)
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark, as some Windows editors write, is not content
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (expected UTF-8 YAML or JSON)") from None
    try:
        data = _parse_text(text, suffix)
    except ValueError as exc:
        raise ConfigError(f"{path}: not valid {suffix.lstrip('.').upper()}: {why_unreadable(exc)}") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply to be a config") from None
    return {} if data is None else data


def load_config(path: str | Path) -> SimConfig:
    """Read a YAML or JSON task config; keys left out keep the defaults."""
    data = read_config_data(path)
    path = Path(path)
    try:
        return SimConfig.from_dict(data)
    except ConfigError as exc:
        if isinstance(data, dict) and "sim" in data:  # qrkit.train.config.TrainConfig's layout
            raise ConfigError(f"{path}: a training config, not a task config (its task is under sim:); "
                              "`qrkit train --config` takes it") from None
        raise ConfigError(f"{path}: {exc}") from None


def dump_config(config: Any, fmt: str = "yaml") -> str:
    """A config (anything with `to_dict`) as YAML or JSON text that loads back to an equal config."""
    data = config.to_dict()
    if fmt == "json":
        return json.dumps(data, indent=2) + "\n"
    if fmt == "yaml":
        import yaml

        return yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    raise ConfigError(f"unknown config format {fmt!r} (choose from: yaml, json)")


def _parse_text(text: str, suffix: str) -> Any:
    """JSON for .json, else YAML (the caller allows only .json, .yaml and .yml)."""
    if suffix == ".json":
        return loads(text)
    import yaml

    class NoAliases(yaml.SafeLoader):
        def fetch_alias(self) -> NoReturn:  # a config never needs one; an alias bomb is all aliases
            raise yaml.YAMLError(f"aliases (*name) are not allowed in a qrkit config ({self.get_mark()})")

        def construct_mapping(self, node: Any, deep: bool = False) -> dict[Any, Any]:
            # PyYAML keeps the last of two equal keys without a word: a typo'd copy would win unseen.
            seen: set[Any] = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=deep)
                if not isinstance(key, (str, int, float, bool)) and key is not None:
                    raise yaml.YAMLError(f"a mapping key that is a {type(key).__name__} (line "
                                         f"{key_node.start_mark.line + 1}); keys are names")
                if key in seen:
                    raise yaml.YAMLError(f"the key {key!r} is given twice in one mapping (again on line "
                                         f"{key_node.start_mark.line + 1})")
                seen.add(key)
            return super().construct_mapping(node, deep=deep)

    try:
        return yaml.load(text, Loader=NoAliases)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        # the file is named already: its stand-in name only lengthens the line
        raise ValueError(str(exc).replace('in "<unicode string>", ', "")) from None


def _get(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


# Config fields that must match between a log and the agent: what the actions mean and what the
# observations look like. Rewards may differ (they are recorded values, the log's own task).
_MUST_MATCH = [
    ("robot", "actions"), ("robot", "control_period"),
    ("camera", "width"), ("camera", "height"), ("camera", "frame_stack"), ("camera", "fov_deg"),
    ("camera", "mount_height"), ("lidar", "beams"), ("lidar", "angle_min_deg"), ("lidar", "angle_max_deg"),
    ("lidar", "range_min"), ("lidar", "range_max"),
]
_MUST_MATCH_SEEN = {"camera": [("camera", "near"), ("camera", "far")]}
"""Fields that change what a sensor shows but not its arrays' shapes, by sensor: they must match only for an
agent that reads that sensor (a lidar agent trained at one far plane drives the same at another)."""


class DatasetMismatchError(ConfigError):
    """A dataset or checkpoint was made with actions or sensors other than the ones in use."""


def check_compatible(source: Path, recorded: dict, sim: SimConfig, sensors: Collection[str]) -> None:
    """Refuse `source` (a dataset or checkpoint made with config `recorded`) unless it fits `sim` for an agent
    that reads `sensors` (`qrkit.sim.sensors.SENSORS` names)."""
    ours = sim.to_dict()
    for section, key in _MUST_MATCH + [pair for sensor in sensors for pair in _MUST_MATCH_SEEN.get(sensor, [])]:
        part = recorded.get(section) if isinstance(recorded, dict) else None
        theirs = part.get(key) if isinstance(part, dict) else None
        if theirs != ours[section][key]:
            raise DatasetMismatchError(
                f"{source}: made with {section}.{key} = {theirs!r}, but here it is {ours[section][key]!r}; "
                "actions or observations would not mean the same"
            )

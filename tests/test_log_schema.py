"""qrkit.log.schema: ros2msg schema texts equal what ROS 2 tools generate, and parse with rosbags."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

from qrkit.log import messages as msg
from qrkit.log import schema
from qrkit.log.schema import definition, schema_text

STEP, QUANTILES = "qrkit_msgs/msg/Step", "qrkit_msgs/msg/ActionQuantiles"
QRKIT_TYPES = {STEP, QUANTILES}
STANDARD_TYPES = sorted({t for t in msg.TOPIC_TYPES.values() if t != STEP})
SEPARATOR = "=" * 80
REPO_SCHEMAS = Path(__file__).resolve().parents[1] / "schemas"

# Every type a qrkit log embeds: the topic types and everything they use.
ALL_TYPES = sorted({
    "sensor_msgs/msg/Image", "sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage",
    "geometry_msgs/msg/TwistStamped", STEP, QUANTILES, "std_msgs/msg/Header", "builtin_interfaces/msg/Time",
    "geometry_msgs/msg/PoseWithCovariance", "geometry_msgs/msg/Pose", "geometry_msgs/msg/Point",
    "geometry_msgs/msg/Quaternion", "geometry_msgs/msg/TwistWithCovariance", "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/Vector3", "geometry_msgs/msg/TransformStamped", "geometry_msgs/msg/Transform",
    # format 2: the camera model and the scene markers
    "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/RegionOfInterest", "visualization_msgs/msg/MarkerArray",
    "visualization_msgs/msg/Marker", "std_msgs/msg/ColorRGBA", "builtin_interfaces/msg/Duration",
    "sensor_msgs/msg/CompressedImage", "visualization_msgs/msg/UVCoordinate", "visualization_msgs/msg/MeshFile",
})


@pytest.fixture(scope="module")
def jazzy():
    return get_typestore(Stores.ROS2_JAZZY)


def test_standard_types_cover_every_topic_but_step():
    assert STANDARD_TYPES == [
        "geometry_msgs/msg/TwistStamped", "nav_msgs/msg/Odometry", "sensor_msgs/msg/CameraInfo",
        "sensor_msgs/msg/Image", "sensor_msgs/msg/LaserScan", "tf2_msgs/msg/TFMessage",
        "visualization_msgs/msg/MarkerArray",
    ]


@pytest.mark.parametrize("type_name", STANDARD_TYPES)
def test_schema_text_equals_rosbags_generated_msgdef(jazzy, type_name):
    assert schema_text(type_name) == jazzy.generate_msgdef(type_name, ros_version=2)[0]


@pytest.mark.parametrize("type_name", sorted(set(ALL_TYPES) - QRKIT_TYPES))
def test_each_definition_equals_the_jazzy_one(jazzy, type_name):
    """Own definitions (no dependencies inlined) equal ROS 2 Jazzy's, comment-free."""
    own = jazzy.generate_msgdef(type_name, ros_version=2)[0].split(SEPARATOR, 1)[0]
    assert definition(type_name) == own


def test_odometry_dependencies_in_depth_first_order_of_first_use():
    text = schema_text("nav_msgs/msg/Odometry")
    names = [line[len("MSG: "):] for line in text.splitlines() if line.startswith("MSG: ")]
    assert names == [
        "std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose",
        "geometry_msgs/Point", "geometry_msgs/Quaternion", "geometry_msgs/TwistWithCovariance",
        "geometry_msgs/Twist", "geometry_msgs/Vector3",
    ]
    assert text.count(SEPARATOR + "\n") == len(names)


def test_each_dependency_is_embedded_once():
    for type_name in msg.TOPIC_TYPES.values():
        names = [line for line in schema_text(type_name).splitlines() if line.startswith("MSG: ")]
        assert len(names) == len(set(names)), type_name


def test_step_schema_text_exactly():
    assert schema_text(STEP) == (
        (REPO_SCHEMAS / "qrkit_msgs/msg/Step.msg").read_text().rstrip("\n")
        + "\n" + SEPARATOR + "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
        + SEPARATOR + "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    )


def _step_msg_fields() -> list[tuple[str, str]]:
    """(type, name) of each field of Step.msg, read from the file by hand."""
    fields = []
    for line in (REPO_SCHEMAS / "qrkit_msgs/msg/Step.msg").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            type_, name = line.split()
            fields.append((type_, name))
    return fields


def test_step_msg_fields():
    assert _step_msg_fields() == [
        ("std_msgs/Header", "header"), ("uint32", "episode"), ("uint32", "step"), ("int32", "action"),
        ("float64", "reward"), ("float64", "reward_obstacle"), ("float64", "reward_progress"),
        ("float64", "reward_smoothness"), ("float64", "reward_goal"), ("float64", "reward_collision"),
        ("bool", "terminated"), ("bool", "truncated"), ("string", "outcome"), ("float32", "goal_distance"),
        ("float32", "goal_angle"), ("float64", "path_length"),
    ]


def test_step_schema_parses_with_rosbags_and_fields_match_step_msg():
    types = get_types_from_msg(schema_text(STEP), STEP)
    assert sorted(types) == ["builtin_interfaces/msg/Time", "qrkit_msgs/msg/Step", "std_msgs/msg/Header"]
    consts, fields = types[STEP]
    assert consts == []
    parsed = []
    for name, (node, detail) in fields:
        if node == Nodetype.BASE:
            parsed.append((detail[0], name))
        else:
            assert node == Nodetype.NAME
            package, _, type_ = detail.split("/")
            parsed.append((f"{package}/{type_}", name))
    assert parsed == _step_msg_fields()
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    for dep in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time"):
        assert types[dep] == jazzy.fielddefs[dep]


def test_step_registers_and_regenerates(jazzy):
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(schema_text(STEP), STEP))
    without_comments = "".join(
        line for line in schema_text(STEP).splitlines(keepends=True) if not line.startswith("#")
    )
    assert store.generate_msgdef(STEP, ros_version=2)[0] == without_comments


_CDR_KINDS = {"uint8": "u1", "bool": "?", "int32": "<i4", "uint32": "<u4", "float32": "<f4", "float64": "<f8",
              "string": "string"}


def test_step_cdr_fields_follow_the_schema():
    """qrkit's flattened CDR layout of Step is the schema's fields, header expanded, in order."""
    expected = [("stamp.sec", "<i4"), ("stamp.nanosec", "<u4"), ("frame_id", "string")]
    expected += [(name, _CDR_KINDS[type_]) for type_, name in _step_msg_fields()[1:]]
    assert list(msg.FIELDS[STEP]) == expected


def test_msg_files_ship_inside_the_installed_package():
    package = resources.files("qrkit.schemas")
    for type_name in ALL_TYPES:
        pkg, _, name = type_name.split("/")
        shipped = package.joinpath(pkg, "msg", f"{name}.msg")
        assert shipped.is_file(), type_name
        assert shipped.read_text() == (REPO_SCHEMAS / pkg / "msg" / f"{name}.msg").read_text()
        assert definition(type_name) == shipped.read_text()


def test_shipped_files_are_exactly_the_needed_ones():
    package = resources.files("qrkit.schemas")
    shipped = sorted(
        f"{pkg.name}/msg/{f.name[:-4]}"
        for pkg in package.iterdir() if pkg.is_dir() and pkg.joinpath("msg").is_dir()
        for f in pkg.joinpath("msg").iterdir() if f.name.endswith(".msg")
    )
    assert shipped == ALL_TYPES


def test_schema_text_ends_with_one_newline():
    for type_name in msg.TOPIC_TYPES.values():
        text = schema_text(type_name)
        assert text.endswith("\n") and not text.endswith("\n\n"), type_name


# -- the dependency scanner on hand-written definitions --------------------------------------


def test_field_scanner_skips_constants_comments_and_bounds(monkeypatch):
    texts = {
        "demo_msgs/msg/Outer": (
            "# a comment naming geometry_msgs/Point\n"
            "int32 FOO=1\n"
            "string NAME = \"x=y\"\n"
            "uint8 LIMIT = 3  # constant\n"
            "\n"
            "Inner first\n"
            "string<=10 label\n"
            "int32[<=5] small\n"
            "geometry_msgs/Point[<=3] points  # bounded array of a complex type\n"
            "demo_msgs/Inner[] again\n"
            "std_msgs/Header header\n"
        ),
        "demo_msgs/msg/Inner": "builtin_interfaces/Time[2] stamps\nfloat64 value 1.5\n",
        "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
        "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
        "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    }
    monkeypatch.setattr(schema, "definition", texts.__getitem__)
    assert schema._field_types("demo_msgs/msg/Outer") == [
        "demo_msgs/msg/Inner", "geometry_msgs/msg/Point", "demo_msgs/msg/Inner", "std_msgs/msg/Header",
    ]
    assert schema._dependencies("demo_msgs/msg/Outer") == [
        "demo_msgs/msg/Inner", "builtin_interfaces/msg/Time", "geometry_msgs/msg/Point", "std_msgs/msg/Header",
    ]

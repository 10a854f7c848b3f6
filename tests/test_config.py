"""Config: presets, file round trips and strict, single-line, field-naming errors."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
import yaml

from qrkit.config import PRESETS, SimConfig, dump_config, load_config, preset
from qrkit.errors import ConfigError, QrkitError


def one_line_error(excinfo) -> str:
    message = str(excinfo.value)
    assert "\n" not in message and "\r" not in message, message
    assert isinstance(excinfo.value, QrkitError)
    return message


def test_presets_load():
    assert set(PRESETS) >= {"paper", "small"}
    paper, small = preset("paper"), preset("small")
    assert paper == SimConfig()  # the paper preset is the defaults
    assert paper.world.size == 30.0 and paper.world.num_obstacles == 40
    assert paper.world.min_start_goal_distance == 20.0 and paper.world.goal_radius == 0.5
    assert small.world.size == 10.0 and small.world.num_obstacles == 5
    assert small.world.min_start_goal_distance == 5.0 and small.episode.max_steps == 150
    # Same robot, sensors and reward; each camera sees across its whole world (to the far corner).
    for section in ("robot", "lidar", "reward"):
        assert getattr(small, section) == getattr(paper, section)
    assert dataclasses.replace(small.camera, far=paper.camera.far) == paper.camera
    for config in (paper, small):
        assert config.camera.far >= config.world.size * math.sqrt(2)


def test_preset_returns_a_fresh_copy():
    a = preset("small")
    a.world.size = 99.0
    assert preset("small").world.size == 10.0
    assert PRESETS["small"]["world"]["size"] == 10.0


def test_unknown_preset_lists_the_choices():
    with pytest.raises(ConfigError) as info:
        preset("papr")
    message = one_line_error(info)
    assert "'papr'" in message and "paper" in message and "small" in message


@pytest.mark.parametrize("name", ["paper", "small"])
@pytest.mark.parametrize("fmt,suffix", [("yaml", ".yaml"), ("yaml", ".yml"), ("json", ".json")])
def test_dump_load_round_trip(tmp_path, name, fmt, suffix):
    config = preset(name)
    path = tmp_path / f"config{suffix}"
    path.write_text(dump_config(config, fmt))
    again = load_config(path)
    assert again == config
    assert again.robot.actions == config.robot.actions and isinstance(again.robot.actions[0], tuple)


def test_round_trip_of_unusual_values(tmp_path):
    config = preset("small")
    config.robot.actions = ((0.25, -0.125), (1e-3, 1e3), (-0.5, 0.0))
    config.robot.collision_step = 1e-5
    config.world.size = 12.5
    config.reward.walls_are_obstacles = False
    config.reward.collision_penalty = -1e12
    config.camera.width = 64
    for fmt in ("yaml", "json"):
        path = tmp_path / f"c.{fmt}"
        path.write_text(dump_config(config, fmt))
        assert load_config(path) == config


def test_dump_is_plain_data():
    data = yaml.safe_load(dump_config(preset("paper"), "yaml"))
    assert data == json.loads(dump_config(preset("paper"), "json")) == preset("paper").to_dict()
    assert data["robot"]["actions"][0] == [1.0, -1.0]


def test_dump_unknown_format():
    with pytest.raises(ConfigError, match="toml"):
        dump_config(preset("paper"), "toml")


def test_partial_file_keeps_defaults(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("world:\n  size: 12.0\nepisode:\n  max_steps: 7\n")
    config = load_config(path)
    assert config.world.size == 12.0 and config.episode.max_steps == 7
    assert config.world.num_obstacles == 40 and config.lidar == SimConfig().lidar


def test_empty_file_is_the_defaults(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("")
    assert load_config(path) == SimConfig()


def test_int_accepted_for_float():
    config = SimConfig.from_dict({"world": {"size": 12}})
    assert config.world.size == 12.0 and isinstance(config.world.size, float)


@pytest.mark.parametrize("data,field", [
    ({"world": {"sizee": 10}}, "world.sizee"),
    ({"lidar": {"beam": 10}}, "lidar.beam"),
    ({"wrld": {}}, "wrld"),
    ({"reward": {"goal_reward": 1.0, "zz": 1}}, "reward.zz"),
])
def test_unknown_key_names_the_field(data, field):
    with pytest.raises(ConfigError) as info:
        SimConfig.from_dict(data)
    message = one_line_error(info)
    assert message.startswith(f"{field}: unknown key")


def test_unknown_key_lists_the_known_ones():
    with pytest.raises(ConfigError) as info:
        SimConfig.from_dict({"world": {"sizee": 10}})
    assert "size" in str(info.value) and "num_obstacles" in str(info.value)


@pytest.mark.parametrize("data,field", [
    ({"world": {"size": "big"}}, "world.size"),           # string for float
    ({"world": {"size": None}}, "world.size"),
    ({"world": {"size": True}}, "world.size"),             # bool for float
    ({"world": {"size": float("nan")}}, "world.size"),
    ({"world": {"size": float("inf")}}, "world.size"),
    ({"world": {"num_obstacles": 5.0}}, "world.num_obstacles"),  # float for int
    ({"world": {"num_obstacles": "5"}}, "world.num_obstacles"),
    ({"episode": {"max_steps": False}}, "episode.max_steps"),    # bool for int
    ({"reward": {"walls_are_obstacles": 1}}, "reward.walls_are_obstacles"),
    ({"reward": {"walls_are_obstacles": "yes"}}, "reward.walls_are_obstacles"),
    ({"camera": {"width": 80.5}}, "camera.width"),
    ({"robot": {"actions": "fast"}}, "robot.actions"),
    ({"robot": {"actions": [[1.0, 0.0], [1.0]]}}, "robot.actions[1]"),
    ({"robot": {"actions": [[1.0, "x"]]}}, "robot.actions[0]"),
    ({"world": 5}, "world"),
])
def test_wrong_type_names_the_field(data, field):
    with pytest.raises(ConfigError) as info:
        SimConfig.from_dict(data)
    message = one_line_error(info)
    assert message.startswith(f"{field}: "), message


def test_top_level_must_be_a_mapping():
    with pytest.raises(ConfigError) as info:
        SimConfig.from_dict([1, 2])
    assert one_line_error(info).startswith("config: expected a mapping")


@pytest.mark.parametrize("data,field", [
    ({"world": {"size": -1.0}}, "world.size"),
    ({"world": {"size": 0}}, "world.size"),
    ({"world": {"num_obstacles": -1}}, "world.num_obstacles"),
    ({"world": {"obstacle_size": 0.0}}, "world.obstacle_size"),
    ({"world": {"spawn_margin": 15.0}}, "world.spawn_margin"),
    ({"lidar": {"range_min": 10.0}}, "lidar.range_min"),       # range_min >= range_max
    ({"lidar": {"range_min": 5.0, "range_max": 4.0}}, "lidar.range_min"),
    ({"lidar": {"range_min": -0.1}}, "lidar.range_min"),
    ({"lidar": {"beams": 1}}, "lidar.beams"),
    ({"lidar": {"angle_min_deg": 10.0, "angle_max_deg": 10.0}}, "lidar.angle_max_deg"),
    ({"lidar": {"angle_max_deg": 190.0}}, "lidar.angle_max_deg"),
    ({"lidar": {"mount_height": 1.5}}, "lidar.mount_height"),
    ({"camera": {"fov_deg": 200.0}}, "camera.fov_deg"),
    ({"camera": {"fov_deg": 0.0}}, "camera.fov_deg"),
    ({"camera": {"near": 50.0}}, "camera.near"),
    ({"camera": {"frame_stack": 0}}, "camera.frame_stack"),
    ({"camera": {"width": 0}}, "camera.width"),
    ({"robot": {"control_period": 0.0}}, "robot.control_period"),
    ({"robot": {"actions": []}}, "robot.actions"),
    ({"robot": {"collision_step": -0.05}}, "robot.collision_step"),
    ({"episode": {"max_steps": 0}}, "episode.max_steps"),
    ({"reward": {"goal_distance": 0.0}}, "reward.goal_distance"),
])
def test_impossible_value_names_the_field(data, field):
    with pytest.raises(ConfigError) as info:
        SimConfig.from_dict(data)
    message = one_line_error(info)
    assert message.startswith(f"{field}: must"), message
    assert "got" in message


def test_loading_a_bad_value_names_file_and_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("camera:\n  fov_deg: 200\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = one_line_error(info)
    assert str(path) in message and "camera.fov_deg" in message
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"world": {"sizee": 3}}))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = one_line_error(info)
    assert str(path) in message and "world.sizee" in message


def test_missing_file_names_the_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = one_line_error(info)
    assert str(path) in message and "cannot read" in message


def test_directory_is_unreadable(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path)
    assert str(tmp_path) in one_line_error(info)


@pytest.mark.parametrize("name,text", [
    ("bad.yaml", "world: [1, 2\n  size: 3\n"),
    ("bad.yml", "world:\n  size: 3\n   x: : 4\n\t- y\n"),
    ("bad.json", '{"world": {"size": 3,}}'),
    ("bad.json", "{\n\n  'world': 1\n}"),
])
def test_invalid_syntax_names_the_file(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = one_line_error(info)
    assert str(path) in message and "not valid" in message


def test_file_that_is_not_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = one_line_error(info)
    assert str(path) in message and "expected a mapping" in message


def test_unknown_extension(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text("[world]\nsize = 3\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = one_line_error(info)
    assert str(path) in message and ".toml" in message


def test_binary_file_names_the_file(tmp_path):
    path = tmp_path / "model.yaml"
    path.write_bytes(b"\xff\xfe\x00\x81 binary")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in one_line_error(info)


def test_non_string_keys_name_the_field(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("world:\n  1: 2\n  sizee: 3\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert "world." in one_line_error(info)


def test_huge_integer_names_the_field():
    with pytest.raises(ConfigError) as info:
        SimConfig.from_dict({"world": {"size": 10**400}})
    assert one_line_error(info).startswith("world.size: ")


def test_validate_returns_self_and_to_dict_is_json():
    config = preset("small")
    assert config.validate() is config
    assert SimConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


def test_paper_lidar_is_table_iii_on_the_paper_task_from_lidar():
    from qrkit.train.config import train_preset

    lidar, paper = train_preset("paper-lidar"), train_preset("paper")
    assert lidar.sim == paper.sim == preset("paper")
    table_iii = ("algo", "per", "gamma", "learning_rate", "epsilon_final", "replay_size", "quantiles",
                 "target_update", "batch_size")
    assert {name: getattr(lidar.agent, name) for name in table_iii} == {
        "algo": "qr-d3qn", "per": True, "gamma": 0.99, "learning_rate": 1e-4, "epsilon_final": 0.1,
        "replay_size": 40000, "quantiles": 30, "target_update": 800, "batch_size": 32}
    assert lidar.agent.observation == "lidar" and lidar.steps <= paper.steps == 435000


def test_configs_stored_before_obstacle_mode_read_back_as_they_ran():
    from qrkit.config import stored_sim_config

    old = preset("small").to_dict()
    del old["reward"]["obstacle_mode"]
    old["reward"]["walls_are_obstacles"] = True
    assert stored_sim_config(old).reward.obstacle_mode == "per_step"
    assert SimConfig.from_dict(old).reward.obstacle_mode == "on_entry"  # a file a person writes: defaults
    assert stored_sim_config(preset("small").to_dict()) == preset("small")


@pytest.mark.parametrize("text,fragments", [
    ('"world\\nsteps: fake": 1\n', ["'world\\nsteps: fake': unknown key"]),  # the key as written, one line
    ("world: {size: " + "x" * 100000 + "}\n", ["world.size: expected a finite number", "(100000 characters)"]),
    ("world: {size: [" + ", ".join(["0"] * 1000) + "]}\n", ["world.size", "a list of 1000 values"]),
    ("world: null\n", ["world: expected a mapping, got null"]),
    ("world: {size: 2001-01-01}\n", ["world.size", "a date value"]),
    ("world: {num_obstacles: " + "9" * 5000 + "}\n", ["integer string conversion: value has 5000 digits"]),
])
def test_errors_show_values_short_and_as_written(tmp_path, text, fragments):
    path = tmp_path / "hostile.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = one_line_error(info)
    assert len(message) < 400 and "sys.set_int_max_str_digits" not in message, message
    for fragment in fragments:
        assert fragment in message, message


def test_config_paths_and_encodings(tmp_path):
    with pytest.raises(ConfigError, match="the config path is empty"):
        load_config("")
    for name in ("task", "task.txt"):
        (tmp_path / name).write_text("{}")
        with pytest.raises(ConfigError) as info:
            load_config(tmp_path / name)
        assert "unknown extension" in one_line_error(info) and "not valid" not in str(info.value)
    bom = tmp_path / "bom.json"  # as some Windows editors save UTF-8
    bom.write_bytes(b"\xef\xbb\xbf" + json.dumps({"world": {"size": 12.0}}).encode())
    assert load_config(bom).world.size == 12.0
    broken = tmp_path / "broken.yaml"
    broken.write_text("world: [1, 2\n")
    with pytest.raises(ConfigError) as info:
        load_config(broken)
    assert "<unicode string>" not in one_line_error(info)


def test_a_training_configs_task_errors_name_the_sim_field(tmp_path):
    from qrkit.train.config import load_train_config

    path = tmp_path / "train.yaml"
    for body, field in (("{world: {num_obstacles: 20000}}", "sim.world.num_obstacles"),
                        ("{reward: {obstacle_mode: x}}", "sim.reward.obstacle_mode"),
                        ("{world: {size: x}}", "sim.world.size")):
        path.write_text(f"sim: {body}\n")
        with pytest.raises(ConfigError) as info:
            load_train_config(path)
        assert one_line_error(info).startswith(f"{path}: {field}:"), str(info.value)


@pytest.mark.parametrize(("change", "sensors", "refused"), [
    ({"camera": {"far": 15.0}}, ("camera", "lidar", "goal"), "camera.far"),  # other images, same arrays
    ({"camera": {"near": 0.1}}, ("camera", "goal"), "camera.near"),
    ({"camera": {"far": 15.0}}, ("lidar", "goal"), None),  # a lidar agent does not see them
    ({"camera": {"width": 64}}, ("lidar", "goal"), "camera.width"),  # the logs' arrays: always
    ({"lidar": {"beams": 90}}, ("camera", "goal"), "lidar.beams"),
    ({"reward": {"goal_reward": 10.0}}, ("camera", "lidar", "goal"), None),  # recorded rewards are the log's own
])
def test_a_checkpoint_or_log_fits_the_task_in_what_its_agent_reads(change, sensors, refused, tmp_path):
    from qrkit.config import DatasetMismatchError, check_compatible

    made = preset("paper").to_dict()
    for section, values in change.items():
        made[section].update(values)
    if refused is None:
        check_compatible(tmp_path / "run", made, preset("paper"), sensors)
    else:
        with pytest.raises(DatasetMismatchError, match=rf"run: made with {refused} = .*, but here it is"):
            check_compatible(tmp_path / "run", made, preset("paper"), sensors)

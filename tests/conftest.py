"""Shared fixtures: envs that are always closed, hand-built worlds, a digest of network weights."""

from __future__ import annotations

import copy
import hashlib
import os

import numpy as np
import pytest

from qrkit.config import SimConfig, preset
from qrkit.sim import NavEnv, World

# Off a terminal a command writes a status line every 30 s; on a loaded machine a test's command can take that
# long and its one-line error checks would count the status line. Tests of status lines set their own.
os.environ.setdefault("QRKIT_PROGRESS_SECONDS", "86400")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes more than ~20 s")


@pytest.fixture
def make_env():
    """Factory `make_env(preset_name=... | config=...)` whose envs are closed after the test."""
    envs: list[NavEnv] = []

    def factory(**kwargs) -> NavEnv:
        env = NavEnv(**kwargs)
        envs.append(env)
        return env

    yield factory
    for env in envs:
        env.close()


@pytest.fixture
def small_env(make_env):
    return make_env(preset_name="small")


@pytest.fixture
def paper_env(make_env):
    return make_env(preset_name="paper")


def make_config(name: str = "small", **sections) -> SimConfig:
    """The preset `name` with some fields replaced: make_config(episode={"max_steps": 3})."""
    data = preset(name).to_dict()
    for section, values in sections.items():
        data[section].update(copy.deepcopy(values))
    return SimConfig.from_dict(data)


def hand_world(
    *,
    start=(0.0, 0.0, 0.0),
    goal=(3.0, 0.0),
    obstacles=(),
    size: float = 10.0,
    obstacle_size: float = 1.0,
    goal_radius: float = 0.5,
    wall_thickness: float = 0.2,
) -> World:
    """A world built by hand (cube centres in `obstacles`)."""
    return World(
        size=float(size),
        obstacle_size=float(obstacle_size),
        obstacles=np.asarray(obstacles, dtype=np.float64).reshape(-1, 2),
        goal=np.asarray(goal, dtype=np.float64),
        goal_radius=float(goal_radius),
        start=np.asarray(start, dtype=np.float64),
        wall_thickness=float(wall_thickness),
    )


@pytest.fixture
def world_factory():
    return hand_world


@pytest.fixture
def config_factory():
    return make_config


def state_digest(state_dict) -> str:
    """sha256 of a network's weights (a state dict), name by name: equal only for bit-identical weights."""
    digest = hashlib.sha256()
    for name, tensor in sorted(state_dict.items()):
        digest.update(name.encode() + tensor.cpu().numpy().tobytes())
    return digest.hexdigest()


@pytest.fixture
def weights_digest():
    return state_digest

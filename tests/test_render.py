"""`render_mode="rgb_array"`: a map beside the camera, through Gymnasium, into a video."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import qrkit  # noqa: F401  (registers qrkit/Nav-v0)
from qrkit.sim import NavEnv
from qrkit.sim.render import PANEL

ROBOT = np.array([213, 94, 0], np.uint8)


def _drive(env, steps: int):
    env.reset(seed=5)
    for _ in range(steps):
        *_, terminated, truncated, _ = env.step(2)  # straight at 1 m/s
        if terminated or truncated:
            break
    return env.render()


def test_the_registered_env_renders_a_map_and_the_camera():
    env = gym.make("qrkit/Nav-v0", render_mode="rgb_array", preset_name="small")
    try:
        assert env.spec.max_episode_steps == 400 and env.metadata["render_fps"] == 2
        image = _drive(env, 3)
        assert image.shape == (PANEL, 2 * PANEL, 3) and image.dtype == np.uint8
        assert (image[:, :PANEL] == ROBOT).all(axis=-1).any()  # the robot is on the map
        camera = image[:, PANEL:]
        assert (camera[..., 0] == camera[..., 2]).mean() > 0.9  # gray, apart from the labels
        assert np.array_equal(_drive(env, 3), image)  # same seed, same picture
    finally:
        env.close()


def test_an_unknown_render_mode_is_refused_and_none_renders_nothing():
    with pytest.raises(ValueError, match="render_mode 'ansi'"):
        NavEnv(preset_name="small", render_mode="ansi")
    env = gym.make("qrkit/Nav-v0", preset_name="small")
    try:
        env.reset(seed=0)
        with pytest.warns(UserWarning, match="without a render_mode"):
            assert env.render() is None
    finally:
        env.close()


def test_record_video_writes_an_episode(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    folder = tmp_path / "videos"
    env = RecordVideo(gym.make("qrkit/Nav-v0", render_mode="rgb_array", preset_name="small"), str(folder),
                      episode_trigger=lambda episode: True, disable_logger=True)
    try:
        _drive(env, 400)
        env.reset(seed=6)  # ends the first episode's video
    finally:
        env.close()
    videos = sorted(folder.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000

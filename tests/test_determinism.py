"""Same config, seed and actions give bit-identical rollouts: in one process and across processes."""

from __future__ import annotations

import hashlib
import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

from qrkit.sim import NavEnv

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent


def actions(n: int, seed: int = 123) -> list[int]:
    return [int(a) for a in np.random.default_rng(seed).integers(11, size=n)]


def rollout(env: NavEnv, seed: int, action_list: list[int]) -> list:
    """Everything the env returns, in order: observations, rewards, flags, info, worlds."""
    out = []
    obs, info = env.reset(seed=seed)
    out.append(("reset", obs, info, env.world.to_dict()))
    for action in action_list:
        obs, reward, terminated, truncated, info = env.step(action)
        out.append(("step", obs, reward, terminated, truncated, info))
        if terminated or truncated:
            obs, info = env.reset()  # the next world comes from the env's own seeded generator
            out.append(("reset", obs, info, env.world.to_dict()))
    return out


def _feed(h, value) -> None:
    if isinstance(value, np.ndarray):
        h.update(f"{value.dtype}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, dict):
        for key in value:  # insertion order is part of what must repeat
            h.update(repr(key).encode())
            _feed(h, value[key])
    elif isinstance(value, (list, tuple)):
        h.update(f"[{len(value)}".encode())
        for item in value:
            _feed(h, item)
    elif isinstance(value, float):
        h.update(b"f" + struct.pack("<d", value))
    elif isinstance(value, (bool, int, str, type(None))) or np.isscalar(value):
        h.update(repr(value).encode())
    else:
        raise TypeError(type(value))


def digest(records) -> str:
    h = hashlib.sha256()
    _feed(h, records)
    return h.hexdigest()


def rollout_digests(steps: int = 60) -> dict[str, str]:
    """The digest of a fixed rollout for each preset (run here and in fresh processes)."""
    result = {}
    for name, seed in (("small", 7), ("paper", 3)):
        env = NavEnv(preset_name=name)
        try:
            result[name] = digest(rollout(env, seed, actions(steps)))
        finally:
            env.close()
    return result


def assert_identical(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert type(x) is type(y)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(x, y)
        elif isinstance(x, dict):
            assert list(x) == list(y)
            assert_identical(list(x.values()), list(y.values()))
        elif isinstance(x, (list, tuple)):
            assert_identical(list(x), list(y))
        elif isinstance(x, float):
            assert struct.pack("<d", x) == struct.pack("<d", y)
        else:
            assert x == y


def test_two_envs_in_one_process_are_bit_identical(make_env):
    a, b = make_env(preset_name="small"), make_env(preset_name="small")
    seq = actions(120)
    ra, rb = rollout(a, 11, seq), rollout(b, 11, seq)
    assert sum(r[0] == "reset" for r in ra) >= 2  # at least one episode ended and a new one began
    assert_identical(ra, rb)
    assert digest(ra) == digest(rb)


def test_paper_envs_are_bit_identical(make_env):
    a, b = make_env(preset_name="paper"), make_env(preset_name="paper")
    seq = actions(40, seed=5)
    assert_identical(rollout(a, 2, seq), rollout(b, 2, seq))


def test_interleaved_envs_do_not_disturb_each_other(make_env):
    # Two PyBullet clients stepped alternately give the same as one stepped alone.
    seq = actions(50, seed=9)
    alone = make_env(preset_name="small")
    alone.reset(seed=4)
    expected = []
    for action in seq:
        expected.append(alone.step(action))
        if expected[-1][2] or expected[-1][3]:
            break
    a, b = make_env(preset_name="small"), make_env(preset_name="small")
    a.reset(seed=4)
    b.reset(seed=5)
    for action, step in zip(seq, expected):
        assert_identical(list(a.step(action)), list(step))
        *_, terminated, truncated, _ = b.step(10 - action)
        if terminated or truncated:
            b.reset()


def test_different_seeds_differ(make_env):
    env = make_env(preset_name="small")
    seq = actions(10)
    assert digest(rollout(env, 1, seq)) != digest(rollout(env, 2, seq))


def test_reset_with_the_same_seed_repeats(make_env):
    env = make_env(preset_name="small")
    first_obs, first_info = env.reset(seed=21)
    first_world = env.world.to_dict()
    for action in actions(15):
        *_, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    env.reset(seed=99)
    obs, info = env.reset(seed=21)
    assert env.world.to_dict() == first_world
    assert_identical([obs, info], [first_obs, first_info])


def test_seeded_env_sequence_of_resets_repeats(make_env):
    a, b = make_env(preset_name="small"), make_env(preset_name="small")
    a.reset(seed=8), b.reset(seed=8)
    for _ in range(5):
        assert a.reset()[0]["scan"].tobytes() == b.reset()[0]["scan"].tobytes()
        assert a.world.to_dict() == b.world.to_dict()


def test_fresh_processes_reproduce_the_in_process_digest():
    here = rollout_digests()
    script = "import json, test_determinism as t; print(json.dumps(t.rollout_digests()))"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(TESTS)]), PYTHONHASHSEED="random")
    outputs = []
    for _ in range(2):
        done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                              cwd=str(ROOT), timeout=120, check=True)
        outputs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    assert outputs[0] == outputs[1] == here

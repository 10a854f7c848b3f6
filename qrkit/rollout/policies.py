"""Reference policies that need no training: uniform random, and a scripted go-to-goal.

Both act on the observation alone (never on hidden simulator state), so they run the same way live
and against recorded logs.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from qrkit.config import SimConfig
from qrkit.sim.geometry import cos_sin
from qrkit.sim.kinematics import arc_poses


class Policy(Protocol):
    name: str
    distributional: bool
    """Whether `decide` gives the return distribution behind each action (logged as /qrkit/quantiles)."""

    @property
    def sha256(self) -> str | None:
        """A trained agent's checkpoint digest, recorded with its episodes; None for a built-in policy."""

    def reset(self, seed: int) -> None:
        """Start an episode; stochastic policies reseed here so episodes are reproducible."""

    def act(self, observation: dict[str, np.ndarray]) -> int:
        """The action id for this observation."""

    def decide(self, observation: dict[str, np.ndarray]) -> tuple[int, np.ndarray | None]:
        """`act`'s action and Z(s, ·, τ̂) (actions, quantiles) it was chosen from; None where not
        `distributional`."""

    def describe(self) -> dict[str, object]:
        """What a report needs to tell this policy apart from another of the same name."""


class _Builtin:
    sha256: str | None = None
    distributional = False

    def act(self, observation: dict[str, np.ndarray]) -> int:
        raise NotImplementedError

    def decide(self, observation: dict[str, np.ndarray]) -> tuple[int, np.ndarray | None]:
        return self.act(observation), None

    def describe(self) -> dict[str, object]:
        return {"kind": "builtin"}


class RandomPolicy(_Builtin):
    name = "random"

    def __init__(self, config: SimConfig):
        self._count = len(config.robot.actions)
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, observation: dict[str, np.ndarray]) -> int:
        return int(self._rng.integers(self._count))


class ScriptedPolicy(_Builtin):
    """Greedy go-to-goal with lidar obstacle checks: a baseline any learner should beat.

    Each action's arc is rolled out over `horizon` control periods in the robot frame; an arc is
    safe when every point of it keeps `margin` beyond the body's reach from every lidar return.
    Among safe actions the one ending nearest the goal wins (ties: the lower id); with none safe,
    the robot turns in place toward the side with more free space.
    """

    name = "scripted"

    def __init__(self, config: SimConfig, horizon: int = 2, margin: float = 0.15):
        lidar, robot = config.lidar, config.robot
        self._range_max = lidar.range_max
        self._beams = np.linspace(math.radians(lidar.angle_min_deg), math.radians(lidar.angle_max_deg), lidar.beams)
        self._clearance = 0.5 * math.hypot(robot.length, robot.width) + margin
        self._actions = np.asarray(robot.actions, dtype=np.float64)
        samples = np.linspace(0.0, horizon * robot.control_period, 4 * horizon + 1)[1:]
        # Robot-frame sample points along each action's arc → (A, S, 2), and each arc's end.
        arcs = [arc_poses(np.zeros(3), v, w, samples) for v, w in self._actions]
        self._arc_points = np.stack([a[:, :2] for a in arcs])
        self._arc_ends = self._arc_points[:, -1]
        spins = [i for i, (v, w) in enumerate(self._actions) if v == 0 and w != 0]
        self._turn_left = max(spins, key=lambda i: self._actions[i, 1]) if spins else 0
        self._turn_right = min(spins, key=lambda i: self._actions[i, 1]) if spins else 0

    def reset(self, seed: int) -> None:
        pass  # deterministic

    def act(self, observation: dict[str, np.ndarray]) -> int:
        scan = observation["scan"].astype(np.float64)
        distance, bearing = (float(x) for x in observation["goal"])
        hit = scan < self._range_max
        cos, sin = cos_sin(self._beams[hit])  # libm's: the same actions on every CPU
        points = np.stack([scan[hit] * cos, scan[hit] * sin], axis=1)
        if len(points):
            gaps = np.linalg.norm(self._arc_points[:, :, None, :] - points[None, None], axis=-1)  # (A, S, H)
            safe = gaps.min(axis=(1, 2)) > self._clearance
        else:
            safe = np.ones(len(self._actions), dtype=bool)
        goal = np.array([distance * math.cos(bearing), distance * math.sin(bearing)])
        remaining = np.linalg.norm(self._arc_ends - goal, axis=1)
        if safe.any():
            return int(np.argmin(np.where(safe, remaining, np.inf)))
        half = len(scan) // 2
        return self._turn_left if scan[half:].mean() > scan[:half].mean() else self._turn_right


BUILTIN_POLICIES = {"random": RandomPolicy, "scripted": ScriptedPolicy}


FACTORY = re.compile(r"(?P<module>[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*):(?P<factory>[A-Za-z_]\w*)")
"""`module:factory`, a policy of one's own: `factory(config)` returns an object of the `Policy` protocol."""
POLICY_MEMBERS = ("name", "distributional", "sha256", "reset", "act", "decide", "describe")


def make_policy(spec: str, config: SimConfig, epsilon: float = 0.0) -> Policy:
    """A built-in policy by name, a trained agent from a checkpoint file or run folder, ε-greedy with `epsilon`
    (built-in policies act as they always do), or `module:factory` (`FACTORY`), made by `factory(config)` from
    an importable module."""
    if spec in BUILTIN_POLICIES:
        return BUILTIN_POLICIES[spec](config)
    from qrkit.errors import QrkitError

    factory = FACTORY.fullmatch(spec)
    if factory is not None and not Path(spec).exists():
        return _from_factory(spec, factory["module"], factory["factory"], config)
    if not Path(spec).exists():
        raise QrkitError(f"unknown policy {spec!r}: not {', '.join(BUILTIN_POLICIES)}, nor a checkpoint or run "
                         "folder, nor module:factory")
    from qrkit.rollout.checkpoint_policy import CheckpointPolicy  # torch, only when a checkpoint is asked for

    return CheckpointPolicy(spec, config, epsilon)


def _from_factory(spec: str, module: str, name: str, config: SimConfig) -> Policy:
    """`module.name(config)`, checked to be a policy; what goes wrong is one QrkitError line."""
    import importlib

    from qrkit.errors import QrkitError

    try:
        factory = getattr(importlib.import_module(module), name)
    except ImportError as exc:
        raise QrkitError(f"policy {spec}: cannot import {module} ({type(exc).__name__}: {str(exc)[:120]}); it must "
                         "be installed or on PYTHONPATH") from None
    except AttributeError:
        raise QrkitError(f"policy {spec}: {module} has no {name}") from None
    try:
        policy = factory(config)
    except Exception as exc:  # a stranger's factory: its failure is one line, not our traceback
        raise QrkitError(f"policy {spec}: {name}(config) raised {type(exc).__name__}: {str(exc)[:120]}") from None
    missing = [member for member in POLICY_MEMBERS if not hasattr(policy, member)]
    if missing:
        raise QrkitError(f"policy {spec}: {name}(config) returned no Policy (it lacks {', '.join(missing)}; "
                         "qrkit.rollout.policies.Policy)")
    return policy


def as_policy(spec: str | Policy, config: SimConfig, epsilon: float = 0.0) -> Policy:
    """`make_policy(spec, …)` for a name or a path; a policy object as it is (it acts as it always does, ε aside)."""
    return make_policy(spec, config, epsilon) if isinstance(spec, str) else spec


def policy_name(spec: str | Policy) -> str:
    """What a report calls the policy: the spec as given, or a policy object's name."""
    return spec if isinstance(spec, str) else spec.name


def trained_task(specs: list[str]) -> tuple[str, SimConfig] | None:
    """The first trained agent among `specs` and the task it was trained on: the task to evaluate on when
    none is chosen. None when every policy is built in, or when that agent's path does not exist
    (`make_policy` then says what is wrong)."""
    trained = next((spec for spec in specs if spec not in BUILTIN_POLICIES), None)
    if trained is None or not Path(trained).exists():
        return None
    from qrkit.rollout.checkpoint_policy import trained_sim_config

    return trained, trained_sim_config(trained)


def policy_labels(policies: Sequence[str | Policy]) -> list[str]:
    """A short name for each policy spec, distinct among them: its own name, or a checkpoint's or run
    folder's stem (folders for recorded episodes, legends of the path plots)."""
    labels = []
    for spec in policies:
        path = Path(policy_name(spec))
        base = (path.stem if path.suffix else path.name) or "policy"
        label, n = base, 2
        while label in labels:
            label, n = f"{base}-{n}", n + 1
        labels.append(label)
    return labels

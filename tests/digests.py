"""Short seeded trainings reduced to a digest (every byte) and a few numbers (for a tolerance), for
tests/test_agent_digest.py and `qrkit doctor`'s reference; see that test module.

Run as a script, it prints the JSON record of the cases it is given (all without arguments), in
whatever kernel mode the process was started:

    python tests/digests.py > record.json                                  # this machine's kernels
    MKL_CBWR=AVX2,STRICT ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2 python tests/digests.py
"""

from __future__ import annotations

import hashlib
import json
import struct
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from qrkit.agents.agent import Agent, build_replay
from qrkit.config import preset
from qrkit.rollout.checkpoint_policy import CheckpointPolicy
from qrkit.train.config import train_preset
from qrkit.train.reference import feed_tensors, reference_run

ROOT = Path(__file__).resolve().parent.parent
OBSERVATIONS = ("camera+lidar", "camera", "lidar")
ALGOS = ("dqn", "double-dqn", "dueling-dqn", "d3qn", "qr-dqn", "qr-d3qn")
UPDATE_CASES = (
    [f"fast/{observation}/{algo}/per/float32" for observation in OBSERVATIONS for algo in ALGOS]
    + [f"fast/lidar/{algo}/uniform/float32" for algo in ALGOS]
    + ["paper-literal/camera+lidar/qr-d3qn/per/float32", "paper/camera+lidar/qr-d3qn/per/float32",
       "paper-lidar/lidar/qr-d3qn/per/float32"]
)
"""preset/observation/algorithm/replay/precision of each three-update case."""
FAST_RUN = "fast-run"
"""`qrkit.train.reference.reference_run`: 200 steps of `fast`, its weights, losses and returns (`qrkit doctor`'s)."""
COMMITTED_AGENT = "committed-agent"
"""The committed paper-lidar agent's quantiles for a batch of fixed observations."""
CASES = (*UPDATE_CASES, FAST_RUN, COMMITTED_AGENT)


def synthetic_replay(replay: Any, rng: np.random.Generator, transitions: int = 200) -> dict[str, np.ndarray]:
    """Random episodes of 3 to 12 steps, some ending terminal; → the last observation, stacked as NavEnv stacks."""
    def observation() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        frame = rng.integers(0, 256, (80, 80), dtype=np.uint8)  # drawn even where unused: one stream for all
        return frame, rng.uniform(0.1, 10.0, 180).astype(np.float32), \
            np.array([rng.uniform(0, 10), rng.uniform(-np.pi, np.pi)], np.float32)

    added, frames = 0, []
    while added < transitions:
        frame, scan, goal = observation()
        replay.start_episode({"image": frame[None], "scan": scan, "goal": goal})
        frames = [frame] * 4
        length = int(rng.integers(3, 13))
        for step in range(length):
            frame, scan, goal = observation()
            terminated = step == length - 1 and bool(rng.random() < 0.5)
            replay.add(int(rng.integers(11)), float(rng.normal()), {"image": frame[None], "scan": scan, "goal": goal},
                       terminated)
            frames = [*frames[1:], frame]
            added += 1
    return {"image": np.stack(frames), "scan": scan, "goal": goal}


def updates(case: str) -> dict[str, Any]:
    """Three updates of a fresh agent on a synthetic replay (a target sync after the second)."""
    preset_name, observation, algo, replay_kind, precision = case.split("/")
    config = train_preset(preset_name)
    config.agent.observation, config.agent.algo, config.agent.per = observation, algo, replay_kind == "per"
    config.agent.precision = precision
    config.agent.learning_rate = 0.01  # big steps: the online net's greedy actions part from the target's
    config.validate()
    agent = Agent(config.agent, config.sim, seed=11)
    replay = build_replay(config.agent, config.sim, seed=11)
    seen = synthetic_replay(replay, np.random.default_rng(12))
    digest = hashlib.sha256()
    feed_tensors(digest, agent.online.state_dict())  # the initial weights
    losses, priorities = [], []
    for update in range(3):
        batch = replay.sample(32, beta=0.5)
        update_ = agent.update(batch, gamma=0.99)
        loss, batch_priorities = update_.loss, update_.priorities
        replay.update_priorities(batch.indices, batch_priorities)
        digest.update(struct.pack("<d", loss) + batch_priorities.astype(np.float64).tobytes())
        losses.append(loss)
        priorities += batch_priorities.astype(np.float64).tolist()
        if update == 1:
            agent.sync_target()
    feed_tensors(digest, agent.online.state_dict())
    feed_tensors(digest, agent.target.state_dict())
    quantiles = agent.quantiles(seen)
    digest.update(quantiles.tobytes())
    return {"digest": digest.hexdigest(),
            "numbers": {"losses": losses, "priorities": priorities, "quantiles": quantiles.ravel().tolist()}}


def committed_agent() -> dict[str, Any]:
    policy = CheckpointPolicy(ROOT / "results/paper-lidar/weights-seed0.pt", preset("paper"))
    rng = np.random.default_rng(13)
    digest, quantiles = hashlib.sha256(), []
    for _ in range(8):
        seen = {"image": rng.integers(0, 256, (4, 80, 80), dtype=np.uint8),
                "scan": rng.uniform(0.1, 10.0, 180).astype(np.float32),
                "goal": np.array([rng.uniform(0, 30), rng.uniform(-np.pi, np.pi)], np.float32)}
        action, z = policy.decide(seen)
        assert z.shape == (11, 30) and action == int(z.mean(-1).argmax())
        digest.update(z.tobytes())
        quantiles += z.ravel().tolist()
    return {"digest": digest.hexdigest(), "numbers": {"quantiles": quantiles}}


def record(case: str, scratch: Path) -> dict[str, Any]:
    """The digest and numbers of `case` (one of `CASES`), on one torch thread: threads may split a sum
    differently."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if case == FAST_RUN:
            return reference_run(scratch)
        if case == COMMITTED_AGENT:
            return committed_agent()
        return updates(case)
    finally:
        torch.set_num_threads(threads)


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as scratch:
        print(json.dumps({case: record(case, Path(scratch)) for case in (sys.argv[1:] or CASES)}, indent=1))

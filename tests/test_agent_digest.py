"""Seeded short trainings give the very numbers recorded here, for every observation set and algorithm.

The digests were computed with the code from before the network's sensors became parts and τ an
argument (issue 15). A change that keeps them keeps every number: the parameters' creation order
(so a seed gives the same initial weights), the state dict's names and order (so checkpoints load),
the forward passes, the loss and the update. They are exact: recorded with torch 2.13.0 on a CPU
(AVX512), on one thread; another torch or CPU kind may round differently, and then the digests are
recorded afresh from a commit whose numbers are trusted, never from the change under test.
"""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch

from qrkit.agents.agent import Agent, build_replay
from qrkit.agents.checkpoint import last_checkpoint, load_checkpoint
from qrkit.config import preset
from qrkit.rollout.checkpoint_policy import CheckpointPolicy
from qrkit.train.config import train_preset
from qrkit.train.loop import train

ROOT = Path(__file__).resolve().parent.parent

# preset/observation/algorithm/replay/precision -> sha256 of three updates on a synthetic replay
UPDATES = {
    "fast/camera+lidar/dqn/per/float32": "f234b44516d3df15b5f12aa04ce05fc513e330ffed958c976d660d96b09dd4f1",
    "fast/camera+lidar/double-dqn/per/float32": "13e2b640982d24ba6753308645db91794f5c30f2435f2c5bb71deff5f65e0e2a",
    "fast/camera+lidar/dueling-dqn/per/float32": "8947c08f97cd8ed866f7c29aa191b8c2a98bbad9161fa3fd90694d46a5eaa07f",
    "fast/camera+lidar/d3qn/per/float32": "356c1ccd74df5860cb8bce08e90e66245a463346a98936394ea5cdeda59b8987",
    "fast/camera+lidar/qr-dqn/per/float32": "17daa6ffee40960cee5b1404dbed78835a4afa020f034c8fa98f2ff7fa38f569",
    "fast/camera+lidar/qr-d3qn/per/float32": "b54289a13e861810bc015fd44a7193cf370ba5806a5bb306fc5dd8c388449818",
    "fast/camera/dqn/per/float32": "0d530980c1fbe61a05a69269ae9926db9ee78cc77395026e7b318011e7186aa6",
    "fast/camera/double-dqn/per/float32": "0d530980c1fbe61a05a69269ae9926db9ee78cc77395026e7b318011e7186aa6",
    "fast/camera/dueling-dqn/per/float32": "dc3920e43a7316e7dfc8afb2fa91f388cb0590fe7c71d6861b1c74818812a318",
    "fast/camera/d3qn/per/float32": "0f4d80b7113e618972d2e12df4571f321f88fcaadb2ca5c561cb1a8e2ab29378",
    "fast/camera/qr-dqn/per/float32": "997d8fd078809abf35b2fa993a56446e536bb960add2e927dbf26a4782358ca5",
    "fast/camera/qr-d3qn/per/float32": "f825c44b518d49bee4ff9e37df43074eb3be2883a3ae3e1d2855ca5396b3497a",
    "fast/lidar/dqn/per/float32": "9de943600f3a9a3839e5616d2a095460f1b95b3631896b276ec54f988181517e",
    "fast/lidar/double-dqn/per/float32": "1421f829d14d561140aa3c03edbe02c6700e52878de5f94d109142c9b5e7eae0",
    "fast/lidar/dueling-dqn/per/float32": "a408d3d8fefaaf693fd08a720aabee5608224683d27fd8bcf3d93bce6d45f763",
    "fast/lidar/d3qn/per/float32": "4493c816b36ab5904339b097c6936686ac69016b3abf557feaa1e90ed4360d2e",
    "fast/lidar/qr-dqn/per/float32": "b7f7f6e3b6a3fdad90144807d131956ea9c0549ceb0b6aa4cfec8aeea5906ce6",
    "fast/lidar/qr-d3qn/per/float32": "823661b7451644bfa3616ccac0a477b43e08745f6713dcd9a0a9cb287f883e72",
    "fast/lidar/dqn/uniform/float32": "bf9ada33d825c3a19cbde5e0dd7fbe3ad610e3f5e051603470d9a4250aaa846b",
    "fast/lidar/double-dqn/uniform/float32": "153f8df00264326f5e57af4ae34c34446049f17ef6a46b0b84d18e7feb50ea6a",
    "fast/lidar/dueling-dqn/uniform/float32": "5272e57e9c1d0fc5149d4a827909ad3cce485765dd8f7ba542e88a9b602b5ea2",
    "fast/lidar/d3qn/uniform/float32": "53b7c811b10f99846c2e0ffeee4081ee9a332bcb74f391047845a35eed0c3dae",
    "fast/lidar/qr-dqn/uniform/float32": "f94c1760f3381cbaa8efcde943f34400fb91ba3ef27d3a7e7d7a3b1df92277ee",
    "fast/lidar/qr-d3qn/uniform/float32": "112a15ccbfb00f8aaccbfa320fb9694faa72398f1d2e5c8a0f022bbd307ff699",
    "fast/lidar/qr-d3qn/per/bfloat16": "065b89933e9361029194c0568f682f879cfa2d559f03fcc178956ad530567f31",
    "fast/camera+lidar/qr-d3qn/per/bfloat16": "6516ed9b020467f813660bde3afadf8d3633e1eb85165329749d5046bea47d54",
    "paper/camera+lidar/qr-d3qn/per/float32": "f5ce1bcdd0dda7bf1c037827354ae434101dcbb544abe625c46f3ebab2be05b5",
    "paper-lidar/lidar/qr-d3qn/per/float32": "c97fc9df325d79c74186f04a01c02b6e2b1af60d4439673863fe22665ae67204",
}
FAST_RUN = "499d53e0d1f70d16978c6878b9a228bc92e646d4f2373ca5f12cd6fa725a68d0"
"""sha256 of a 200-step `fast` training run: its last checkpoint's tensors and its logged losses."""
COMMITTED_AGENT = "d165b05236011bc63ae70e6f68e34712b137a9002a2e2cdf45b2bf09f8d4bb7b"
"""sha256 of the committed paper-lidar agent's quantiles for a batch of fixed observations."""


RECORDED_ON = ("2.13.0+cpu", "AVX512")
# Elsewhere the kernels may round differently: there the digests say nothing about the change under test.
pytestmark = pytest.mark.skipif(
    (torch.__version__, torch.backends.cpu.get_cpu_capability()) != RECORDED_ON,
    reason=f"digests recorded with torch {RECORDED_ON[0]} on {RECORDED_ON[1]}",
)


@pytest.fixture(autouse=True)
def one_thread():
    """Threads may split a sum differently; the digests are for one."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def feed_tensors(digest, state_dict) -> None:
    """Every tensor in state dict order: its name, dtype, shape and bytes."""
    for name, tensor in state_dict.items():
        digest.update(f"{name} {tensor.dtype} {tuple(tensor.shape)}".encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())


def synthetic_replay(replay, rng: np.random.Generator, transitions: int = 200) -> dict[str, np.ndarray]:
    """Random episodes of 3 to 12 steps, some ending terminal; → the last observation, stacked as NavEnv stacks."""
    def observation():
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


def updates_digest(preset: str, observation: str, algo: str, per: bool, precision: str) -> str:
    config = train_preset(preset)
    config.agent.observation, config.agent.algo, config.agent.per = observation, algo, per
    config.agent.precision = precision
    config.agent.learning_rate = 0.01  # big steps: the online net's greedy actions part from the target's
    config.validate()
    agent = Agent(config.agent, config.sim, seed=11)
    replay = build_replay(config.agent, config.sim, seed=11)
    seen = synthetic_replay(replay, np.random.default_rng(12))
    digest = hashlib.sha256()
    feed_tensors(digest, agent.online.state_dict())  # the initial weights
    for update in range(3):
        batch = replay.sample(32, beta=0.5)
        loss, priorities, _ = agent.update(batch, gamma=0.99)
        replay.update_priorities(batch.indices, priorities)
        digest.update(struct.pack("<d", loss) + priorities.astype(np.float64).tobytes())
        if update == 1:
            agent.sync_target()
    feed_tensors(digest, agent.online.state_dict())
    feed_tensors(digest, agent.target.state_dict())
    digest.update(agent.quantiles(seen).tobytes())
    return digest.hexdigest()


@pytest.mark.parametrize("case", list(UPDATES))
def test_updates_give_the_recorded_numbers(case):
    preset, observation, algo, replay, precision = case.split("/")
    assert updates_digest(preset, observation, algo, replay == "per", precision) == UPDATES[case]


def test_a_short_fast_run_gives_the_recorded_checkpoint(tmp_path):
    config = train_preset("fast")
    config.steps, config.checkpoint_every, config.log_every = 200, 200, 50
    config.agent.learning_starts, config.agent.target_update = 64, 50
    config.validate()
    train(tmp_path / "run", config, seed=3)
    payload = load_checkpoint(last_checkpoint(tmp_path / "run"))
    digest = hashlib.sha256()
    for part in ("online", "target"):
        feed_tensors(digest, payload["agent"][part])
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    losses = [row["loss"] for row in rows if row["kind"] == "train"]
    returns = [row["return"] for row in rows if row["kind"] == "episode"]
    assert len(losses) == 4 and returns
    digest.update(struct.pack(f"<{len(losses)}d", *losses) + struct.pack(f"<{len(returns)}d", *returns))
    assert digest.hexdigest() == FAST_RUN


def test_the_committed_agent_loads_and_gives_the_recorded_quantiles():
    policy = CheckpointPolicy(ROOT / "results/paper-lidar/weights-seed0.pt", preset("paper"))
    rng = np.random.default_rng(13)
    digest = hashlib.sha256()
    for _ in range(8):
        seen = {"image": rng.integers(0, 256, (4, 80, 80), dtype=np.uint8),
                "scan": rng.uniform(0.1, 10.0, 180).astype(np.float32),
                "goal": np.array([rng.uniform(0, 30), rng.uniform(-np.pi, np.pi)], np.float32)}
        action, z = policy.decide(seen)
        assert z.shape == (11, 30) and action == int(z.mean(-1).argmax())
        digest.update(z.tobytes())
    assert digest.hexdigest() == COMMITTED_AGENT

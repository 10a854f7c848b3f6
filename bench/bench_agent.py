"""Agent costs, each against a baseline measured in the same run (best of alternating rounds).

- train: env steps/s of qrkit's real training loop (`qrkit.train.loop.train`, its env swapped for a
  dummy one) against sb3-contrib's `QRDQN` on the same dummy problem: (4, 80, 80) uint8 frames,
  Discrete(11), random rewards, 200-step episodes, next to no env cost. Both: 30 quantiles, a
  Nature-CNN trunk with one 512-unit hidden layer, no dueling, no double, batch 32, train_freq 1,
  learning_starts 100, buffer 10000 (one row each: 40000, filled with random transitions before the
  run), target copy every 800 steps, gradient clipping at 10, CPU,
  ε = 0.01 once learning starts. qrkit's net sees the frames and the goal state (observation
  'camera'; the goal is constant). Timed: the learning phase only, each run in a fresh interpreter
  (each tool as it is used: qrkit's loop tunes glibc malloc, `qrkit.malloc`, sb3 does not). Goal:
  qrkit with uniform replay (as sb3's QRDQN) in float32 >= 1.5x sb3, and >= 1.8x at a full pool
  (both at 40000, where the target cache serves few rows). Further rows: PER, bfloat16 autocast
  (agent.precision), the camera+lidar net (unprojected), glibc's malloc left as it comes, and the
  reproducible mode (`qrkit.kernels`: MKL, oneDNN and ATen capped at AVX2, its cost against the
  default kernels' "uniform replay" row); then each part's median cost.
- update: updates/s (sample + update + priorities) of the `paper-literal` agent (qr-d3qn, camera + lidar,
  30 quantiles, dueling, double, batch 32, PER) from a filled replay, against a naive update of
  the same network and loss (see `NaiveUpdate`), both with a target pass over every s′ (no target
  cache); goal >= 20 updates/s.
- prefill: transitions/s of `qrkit.train.prefill.prefill` into a fresh replay (camera + lidar with
  frames, and lidar only) against plain `mcap` iteration over every message of the same files;
  goal >= 0.7.
- memory: the paper replay at 40000 transitions, filled, in a fresh interpreter
  (bench/bench_replay_memory.py); goal <= 0.5 GB.

    python bench/bench_agent.py [--only train,update,prefill,memory] [--repeats 2] [--threads N] [--quick]
                                [--variants "uniform replay; uniform, reproducible mode"]

torch keeps its default thread count unless --threads is given, and OpenMP its default (spinning)
wait policy: that is what training runs with, and PASSIVE makes qrkit's training ~3x slower on an
idle machine. On a machine loaded by other work (load ~5 on these 2 cores) the spinning waits slowed
qrkit's update ~40x (its LSTM ~400x) but sb3's train step only ~2x, so the ratios measure the load:
run it on an idle machine, or compare both under OMP_WAIT_POLICY=PASSIVE. Each bench prints the
threads, the policy and the load average.

`train` needs sb3-contrib (benchmark-only): pip install sb3-contrib -c constraints.txt
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from bench_log import time_plain_read  # the same baseline as the reader benchmark (bench/ is on sys.path)

from qrkit.agents.agent import Agent, Update, build_replay
from qrkit.agents.config import AgentConfig
from qrkit.agents.losses import quantile_midpoints
from qrkit.agents.networks import parameter_count, q_values
from qrkit.agents.replay import Batch, ReplayBuffer
from qrkit.agents.target_cache import TargetCache
from qrkit.config import SimConfig, preset

BENCHES = ("train", "update", "prefill", "memory")
EPISODE_STEPS = 200  # dummy env episode length (truncation)
LEARNING_STARTS = 100
WARM_STEPS = 150  # learning_starts + 50 updates before the timed window
LOG_EVERY = 50  # qrkit's on_progress cadence: the timed window starts and ends on these rows
BUFFER = 10000  # both tools' replay size, but in the full-pool rows
FULL_POOL = 40000  # Table III's experience pool
SB3_FULL = "sb3, full pool"


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def machine_load(start: float, end: float | None = None) -> str:
    """What the numbers ran under (see the module docstring on OMP_WAIT_POLICY). Both loads are one-minute
    averages: the start's still counts work stopped just before, so an idle run shows in the end's."""
    at_end = "" if end is None else f", {end:.1f} at the end"
    return (f"load average {start:.1f} at the start{at_end} on {os.cpu_count()} cores, "
            f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}")


# =============================================================================================
# 1. training loop: qrkit vs sb3-contrib QRDQN on one dummy problem
# =============================================================================================


class DummyFrames:
    """Fixed-length episodes of random frames and rewards; the work per step is a few µs.

    Frames cycle through a bank of random images; the observation is the stack of the last
    `frame_stack` frames, oldest first, the first frame repeated after reset (as `NavEnv` does).
    """

    def __init__(self, frame_stack: int, size: int, length: int, seed: int):
        self.length = length
        self.rng = np.random.default_rng(seed)
        self.bank = self.rng.integers(0, 256, (251, size, size), dtype=np.uint8)
        self.t = 0
        self.cursor = 0
        self.stack = np.repeat(self.bank[:1], frame_stack, axis=0)

    def reset(self) -> np.ndarray:
        self.t = 0
        self.cursor = (self.cursor + 1) % len(self.bank)
        self.stack = np.repeat(self.bank[self.cursor][None], len(self.stack), axis=0)
        return self.stack

    def step(self) -> tuple[np.ndarray, float, bool]:
        self.t += 1
        self.cursor = (self.cursor + 1) % len(self.bank)
        self.stack = np.concatenate((self.stack[1:], self.bank[self.cursor][None]))  # a new array
        return self.stack, float(self.rng.standard_normal()), self.t >= self.length


def make_sb3_env(sim: SimConfig, seed: int):
    import gymnasium as gym
    from gymnasium import spaces

    class DummyImageEnv(gym.Env):
        """The dummy problem as sb3 sees it: a channels-first uint8 Box in [0, 255] (an image space)."""

        def __init__(self):
            cam = sim.camera
            self.observation_space = spaces.Box(0, 255, (cam.frame_stack, cam.height, cam.width), np.uint8)
            self.action_space = spaces.Discrete(len(sim.robot.actions))
            self.frames = DummyFrames(cam.frame_stack, cam.width, EPISODE_STEPS, seed)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return self.frames.reset(), {}

        def step(self, action):
            observation, reward, truncated = self.frames.step()
            return observation, reward, False, truncated, {}

    return DummyImageEnv()


class DummyNavEnv:
    """The same problem in `NavEnv`'s shape: frames + a constant scan and goal (so only the camera matters)."""

    def __init__(self, sim: SimConfig, seed: int):
        self.frames = DummyFrames(sim.camera.frame_stack, sim.camera.width, EPISODE_STEPS, seed)
        self.scan = np.full(sim.lidar.beams, sim.lidar.range_max / 2, np.float32)
        self.goal = np.array([5.0, 0.3], np.float32)

    def _observation(self, image: np.ndarray) -> dict[str, np.ndarray]:
        return {"image": image, "scan": self.scan, "goal": self.goal}

    def reset(self, *, seed=None, options=None):
        return self._observation(self.frames.reset()), {}

    def step(self, action):
        image, reward, truncated = self.frames.step()
        info = {"outcome": "timeout" if truncated else "", "step": self.frames.t, "path_length": 0.0}
        return self._observation(image), reward, False, truncated, info

    def close(self) -> None:
        pass


@contextmanager
def dummy_env_in_loop(seed: int):
    """Run the real `train` loop with `DummyNavEnv` in place of `NavEnv`."""
    import qrkit.train.loop as loop

    original = loop.NavEnv
    loop.NavEnv = lambda sim: DummyNavEnv(sim, seed)
    try:
        yield loop.train
    finally:
        loop.NavEnv = original


def time_sb3(sim: SimConfig, steps: int, seed: int, pool: int | None = None):
    """Seconds per env step of QRDQN.learn over `steps` steps after a warm-up of WARM_STEPS; the model.
    With `pool`, the buffer holds that many transitions and is filled with random ones first."""
    try:
        from sb3_contrib import QRDQN
    except ImportError:
        raise SystemExit("bench_agent train needs sb3-contrib: pip install sb3-contrib -c constraints.txt") from None

    model = QRDQN(
        "CnnPolicy", make_sb3_env(sim, seed),
        # The Box is uint8 in [0, 255] with the channels first (smallest axis first), so sb3 takes it
        # as an image as is (no VecTransposeImage). CnnPolicy's net_arch []: NatureCNN (3 convs,
        # 6·6·64 = 2304 features at 80×80, Linear(2304, 512), ReLU) -> Linear(512, A·N).
        # normalize_images (default True) divides the uint8 pixels by 255, as qrkit's network does.
        policy_kwargs={"n_quantiles": 30, "normalize_images": True},
        learning_rate=1e-4, buffer_size=pool or BUFFER, learning_starts=LEARNING_STARTS, batch_size=32,
        train_freq=1, gradient_steps=1, target_update_interval=800, max_grad_norm=10.0,
        exploration_final_eps=0.01, seed=seed, device="cpu", verbose=0,
    )
    if pool:
        fill_sb3_buffer(model.replay_buffer, pool, seed)
    model.learn(total_timesteps=WARM_STEPS)
    start = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    elapsed = time.perf_counter() - start
    if model.num_timesteps != WARM_STEPS + steps:
        raise RuntimeError(f"sb3 ran {model.num_timesteps} steps, expected {WARM_STEPS + steps}")
    return elapsed / steps, model


def fill_sb3_buffer(buffer, transitions: int, seed: int) -> None:
    """Random transitions into sb3's replay buffer until it holds `transitions` (its own `add`)."""
    rng = np.random.default_rng(seed)
    shape = (1, *buffer.obs_shape)
    frames = rng.integers(0, 256, (EPISODE_STEPS + 1, *buffer.obs_shape),
                          dtype=np.uint8)  # reused: content is not timed
    for i in range(transitions):
        t = i % EPISODE_STEPS
        buffer.add(frames[t].reshape(shape), frames[t + 1].reshape(shape), np.array([[i % 11]]),
                   np.array([rng.standard_normal()], np.float32), np.array([t == EPISODE_STEPS - 1]), [{}])


def qrkit_train_config(per: bool, precision: str = "float32", observation: str = "camera", reproducible: bool = False):
    from qrkit.train.config import train_preset

    config = train_preset("paper")
    config.agent = AgentConfig(
        algo="qr-dqn",  # distributional, no double, no dueling: what sb3's QRDQN is
        per=per, observation=observation, quantiles=30, hidden=512, batch_size=32, replay_size=BUFFER,
        learning_starts=LEARNING_STARTS, train_freq=1, target_update=800, max_grad_norm=10.0,
        epsilon_start=1.0, epsilon_final=0.01, epsilon_decay_steps=LEARNING_STARTS, precision=precision,
    )
    config.log_every = LOG_EVERY
    config.checkpoint_every = 10**9  # only the final one, after the timed window
    config.keep_checkpoints = 1
    config.reproducible = reproducible
    return config


def time_qrkit_loop(per: bool, steps: int, seed: int, precision: str = "float32", observation: str = "camera",
                    pool: int | None = None, reproducible: bool = False):
    """Seconds per env step of the real training loop between its rows at WARM_STEPS and the end;
    the trained agent and its replay. With `pool`, the replay holds that many transitions and is
    filled with random ones before the run starts (patched into this process's loop)."""
    config = qrkit_train_config(per, precision, observation, reproducible)
    config.steps = WARM_STEPS + steps
    if pool:
        import qrkit.train.loop as loop

        config.agent.replay_size = pool
        build = loop.build_replay

        def filled(agent_config, sim, seed):
            replay = build(agent_config, sim, seed=seed)
            fill_synthetic(replay, pool, sim, seed)
            return replay

        loop.build_replay = filled
    config.validate()
    stamps: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp, dummy_env_in_loop(seed) as train:
        final = train(Path(tmp) / "run", config, seed=seed,
                      on_progress=lambda row: stamps.__setitem__(row["step"], time.perf_counter()))
    if final.state.updates != config.steps - LEARNING_STARTS + 1:
        raise RuntimeError(f"qrkit made {final.state.updates} updates in {config.steps} steps")
    return (stamps[config.steps] - stamps[WARM_STEPS]) / steps, final.agent, final.replay


def median_ms(call, calls: int = 20) -> float:
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


@dataclass(frozen=True)
class Variant:
    per: bool = False
    precision: str = "float32"
    observation: str = "camera"
    malloc_defaults: bool = False  # glibc malloc as it comes (qrkit.malloc not applied)
    target_cache: bool = True  # False: a target pass over every s′ (qrkit.agents.target_cache off)
    full_pool: bool = False  # the replay (and sb3's buffer) at Table III's 40000, filled before timing
    reproducible: bool = False  # torch's kernels capped at AVX2 (qrkit.kernels), set before torch loads


# The first row is the comparison with sb3 (the same problem: frames alone); the rest show what each
# choice costs or gains.
TRAIN_VARIANTS = {
    "uniform replay": Variant(),
    "PER": Variant(per=True),
    "uniform replay, bfloat16": Variant(precision="bfloat16"),
    "PER, bfloat16": Variant(per=True, precision="bfloat16"),
    "uniform, camera+lidar net": Variant(observation="camera+lidar"),
    "uniform, no target cache": Variant(target_cache=False),
    "uniform, glibc malloc defaults": Variant(malloc_defaults=True),
    "uniform, full pool of 40000": Variant(full_pool=True),  # against sb3 at a full pool too
    "uniform, reproducible mode": Variant(reproducible=True),  # its cost: against "uniform replay"
}


def time_variant(name: str, steps: int, seed: int, threads: int | None) -> tuple[float, float | None]:
    """Seconds per env step of one variant ('sb3' or a TRAIN_VARIANTS key), in this (fresh) process,
    and the fraction of s′ rows the target cache served."""
    if threads:
        torch.set_num_threads(threads)
    if name in ("sb3", SB3_FULL):
        return time_sb3(preset("paper"), steps, seed, FULL_POOL if name == SB3_FULL else None)[0], None
    variant = TRAIN_VARIANTS[name]
    if variant.malloc_defaults:
        import qrkit.train.loop as loop

        loop.keep_freed_memory = lambda: False
    if not variant.target_cache:
        import qrkit.agents.agent as agent_module

        agent_module.TargetCache = lambda limit: TargetCache(limit=0)  # every lookup misses
    seconds, agent, _ = time_qrkit_loop(variant.per, steps, seed, variant.precision, variant.observation,
                                        FULL_POOL if variant.full_pool else None, variant.reproducible)
    return seconds, agent.target_cache.hits / max(agent.target_cache.lookups, 1)


def step_parts(steps: int, threads: int | None) -> str:
    """Median cost of each learning-phase part, for reading the ratio (not part of it). sb3 runs first:
    qrkit's training loop tunes this process's malloc (qrkit.malloc)."""
    if threads:
        torch.set_num_threads(threads)
    sim = preset("paper")
    frames = DummyFrames(sim.camera.frame_stack, sim.camera.width, EPISODE_STEPS, seed=0)
    observation = DummyNavEnv(sim, seed=0)._observation(frames.reset())
    _, model = time_sb3(sim, steps, seed=0)
    image = observation["image"][None]
    sb3 = {"predict": median_ms(lambda: model.predict(image, deterministic=True)),
           "train (sample + update)": median_ms(lambda: model.train(gradient_steps=1, batch_size=32))}
    _, agent, replay = time_qrkit_loop(False, steps, seed=0)
    rng = np.random.default_rng(0)
    batch = replay.sample(32, beta=0.4)
    qrkit = {"act": median_ms(lambda: agent.act(observation, 0.0, rng)),
             "sample": median_ms(lambda: replay.sample(32, beta=0.4)),
             "update with every s′ cached": median_ms(lambda: agent.update(batch, 0.99))}
    agent.target_cache = TargetCache(limit=0)
    qrkit["update with none cached"] = median_ms(lambda: agent.update(batch, 0.99))
    sizes = (parameter_count(agent.online), sum(p.numel() for p in model.policy.quantile_net.parameters()))
    return ("  per-step parts, median of 20 calls (ms): qrkit " + ", ".join(f"{k} {v:.1f}" for k, v in qrkit.items())
            + "; sb3 " + ", ".join(f"{k} {v:.1f}" for k, v in sb3.items())
            + f"\n  parameters: qrkit {sizes[0]}, sb3 {sizes[1]}")


def in_fresh_process(function, *args, env: dict[str, str] | None = None):
    """`function(*args)` in a new interpreter: no allocator, thread-pool or cache state carries over. `env`:
    variables the interpreter starts with (as torch loads in it)."""
    import multiprocessing

    saved = dict(os.environ)
    os.environ.update(env or {})
    try:
        with multiprocessing.get_context("spawn").Pool(1) as pool:
            return pool.apply(function, args)
    finally:
        os.environ.clear()
        os.environ.update(saved)


def bench_train(steps: int, repeats: int, threads: int | None, variants: list[str]) -> None:
    if steps % LOG_EVERY:
        raise SystemExit(f"--train-steps must be a multiple of {LOG_EVERY}")
    try:
        import sb3_contrib
        import stable_baselines3
    except ImportError:
        raise SystemExit("bench_agent train needs sb3-contrib: pip install sb3-contrib -c constraints.txt") from None
    from qrkit.kernels import REPRODUCIBLE_ENV

    names = ["sb3", SB3_FULL, *variants]
    best = dict.fromkeys(names, math.inf)
    hits = {}
    load = os.getloadavg()[0]
    for round_ in range(repeats):
        for name in names:
            env = REPRODUCIBLE_ENV if name in TRAIN_VARIANTS and TRAIN_VARIANTS[name].reproducible else None
            seconds, hits[name] = in_fresh_process(time_variant, name, steps, round_, threads, env=env)
            best[name] = min(best[name], seconds)
    parts = in_fresh_process(step_parts, steps, threads)
    print(f"train: dummy (4, 80, 80) uint8 env, Discrete(11), {EPISODE_STEPS}-step episodes; {steps} timed "
          f"steps after {WARM_STEPS} ({LEARNING_STARTS} before learning); best of {repeats} rounds, each run in "
          f"a fresh interpreter; torch {torch.__version__}, {threads or torch.get_num_threads()} threads; "
          f"sb3-contrib {sb3_contrib.__version__}, stable-baselines3 {stable_baselines3.__version__}; "
          f"{machine_load(load, os.getloadavg()[0])}")
    print("  qrkit: qrkit.train.loop.train, algo qr-dqn (no dueling, no double), observation 'camera' (frames and "
          "goal; the goal is constant), hidden 512, unless the row says otherwise")
    print(f"  sb3-contrib QRDQN (CnnPolicy): {1 / best['sb3']:7.1f} steps/s; with a full pool of {FULL_POOL}: "
          f"{1 / best[SB3_FULL]:.1f} steps/s")
    for name in variants:
        full = TRAIN_VARIANTS[name].full_pool
        ratio = best[SB3_FULL if full else "sb3"] / best[name]
        goal = (f"  (goal >= 1.5: {verdict(ratio >= 1.5)})" if name == "uniform replay" else
                f"  (against sb3 at a full pool; goal >= 1.8: {verdict(ratio >= 1.8)})" if full else "")
        if TRAIN_VARIANTS[name].reproducible and "uniform replay" in best:
            goal = f"  (its speed / the default kernels': {best['uniform replay'] / best[name]:.2f})"
        print(f"  qrkit loop, {name:<30} {1 / best[name]:7.1f} steps/s   ratio qrkit / sb3: {ratio:.2f}   "
              f"target cache hits {hits[name]:4.0%}{goal}")
    print(parts)


# =============================================================================================
# 2. updates/s of the paper-literal network: qrkit's Agent.update vs a naive update
# =============================================================================================


def fill_synthetic(replay: ReplayBuffer, observations: int, sim: SimConfig, seed: int,
                   episode_steps: int = 200) -> int:
    """Write at least `observations` observations in whole episodes of random data → transitions added."""
    rng = np.random.default_rng(seed)
    actions = len(sim.robot.actions)
    written = transitions = 0
    episode = 0
    while written < observations:
        t = min(episode_steps, max(observations - written - 1, 1))
        arrays = {}
        if "image" in replay.observations:
            arrays["image"] = rng.integers(0, 256, (t + 1, sim.camera.height, sim.camera.width), dtype=np.uint8)
        arrays["scan"] = rng.uniform(sim.lidar.range_min, sim.lidar.range_max, (t + 1, sim.lidar.beams)).astype(
            np.float32)
        arrays["goal"] = np.stack([rng.uniform(0, sim.world.size, t + 1), rng.uniform(-np.pi, np.pi, t + 1)],
                                  1).astype(np.float32)
        terminated = np.zeros(t, np.bool_)
        terminated[-1] = episode % 2 == 0  # half the episodes end terminal, half truncated
        replay.add_episode({key: arrays[key] for key in replay.observations}, rng.integers(0, actions, t),
                           rng.standard_normal(t).astype(np.float32), terminated)
        written += t + 1
        transitions += t
        episode += 1
    return transitions


class NaiveUpdate:
    """A straightforward first implementation of the same update (same network, same loss):

    plain for-loop Adam (`foreach=False`) and for-loop gradient clipping; three separate forward
    passes (target and online at s', online at s); the quantile Huber loss and the target computed
    with a Python loop over the batch, one (N, N) pair matrix per sample.
    """

    def __init__(self, agent: Agent):
        self.config = agent.config
        self.online = copy.deepcopy(agent.online)
        self.target = copy.deepcopy(agent.target)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=self.config.learning_rate, foreach=False)
        self.tau = quantile_midpoints(self.online.quantiles)
        self.bound = agent.bound

    def loss(self, batch: Batch, gamma: float) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
        kappa = self.config.kappa
        observation, next_observation = ({key: torch.tensor(x) for key, x in arrays.items()}
                                         for arrays in (batch.observation, batch.next_observation))
        with torch.no_grad():
            target_next = self.target(next_observation, self.tau)  # (B, A, N)
            online_next = self.online(next_observation, self.tau)  # (B, A, N)
            next_action = q_values(online_next).argmax(dim=1)  # double DQN
        current_all = self.online(observation, self.tau)  # (B, A, N)
        per_sample, taken = [], []
        for b in range(len(batch)):
            bootstrap = 0.0 if batch.terminated[b] else gamma
            target = float(batch.reward[b]) + bootstrap * target_next[b, next_action[b]]  # (N,)
            current = current_all[b, int(batch.action[b])]  # (N,)
            taken.append(float(current.detach().mean()))
            u = target[None, :] - current[:, None]  # (N, N): u_ij = target_j - current_i
            huber = torch.where(u.abs() <= kappa, 0.5 * u ** 2, kappa * (u.abs() - 0.5 * kappa))
            weight = (self.tau[:, None] - (u.detach() < 0).float()).abs()
            per_sample.append((weight * huber / kappa).sum(dim=0).mean())  # sum over i, mean over j
        per_sample = torch.stack(per_sample)  # (B,)
        return (torch.tensor(batch.weights) * per_sample).mean(), per_sample, taken

    def update(self, batch: Batch, gamma: float) -> Update:
        loss, per_sample, taken = self.loss(batch, gamma)
        self.optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.online.parameters(), self.config.max_grad_norm, foreach=False)
        self.optimizer.step()
        goals = torch.from_numpy(batch.observation["goal"][:, 0])
        above = 0 if self.bound is None else sum(q > self.bound.at(goals[b:b + 1]).item() for b, q in enumerate(taken))
        return Update(float(loss.detach()), per_sample.detach().numpy(), float(np.mean(taken)), int(above))


def agent_loss(agent: Agent, batch: Batch, gamma: float) -> torch.Tensor:
    """Agent.update's loss without the step: run it on a copy so the agent is left as it was."""
    probe = copy.copy(agent)
    probe.online, probe.target = copy.deepcopy(agent.online), copy.deepcopy(agent.target)
    probe.optimizer = torch.optim.SGD(probe.online.parameters(), lr=0.0)
    probe.target_cache = TargetCache(limit=0)  # computes every row, and leaves the agent's cache alone
    return probe.update(batch, gamma).loss


def time_updates(learner, replay: ReplayBuffer, updates: int, gamma: float) -> float:
    start = time.perf_counter()
    for _ in range(updates):
        batch = replay.sample(32, beta=0.4)
        priorities = learner.update(batch, gamma).priorities
        replay.update_priorities(batch.indices, priorities)
    return (time.perf_counter() - start) / updates


def bench_update(updates: int, repeats: int, transitions: int) -> None:
    from qrkit.train.config import train_preset

    # The network of docs/benchmarks.md's committed rows: the 2304 conv features spliced unprojected (the
    # `paper` preset's projection to 64 makes the head's first layer 18x narrower, the conv's cost the same).
    config = train_preset("paper-literal")
    sim, agent_cfg = config.sim, config.agent  # qr-d3qn, camera+lidar, 30 quantiles, PER, batch 32
    agent_cfg.replay_size = transitions
    agent = Agent(agent_cfg, sim, seed=0)
    # Every s′ through the target network, as the naive update does: the draws of a small replay repeat
    # far more often than Table III's 40000 transitions would, which the cache would turn into speed.
    agent.target_cache = TargetCache(limit=0)
    naive = NaiveUpdate(agent)
    replays = {}
    for name in ("qrkit", "naive"):  # one replay each (same data and seed): priorities evolve apart
        replays[name] = build_replay(agent_cfg, sim, seed=0)
        fill_synthetic(replays[name], transitions + sim.camera.frame_stack, sim, seed=0)
    check = replays["qrkit"].sample(32, beta=0.4, rng=np.random.default_rng(1))
    difference = abs(agent_loss(agent, check, agent_cfg.gamma) - naive.loss(check, agent_cfg.gamma)[0].item())
    for learner, name in ((agent, "qrkit"), (naive, "naive")):  # warm-up
        time_updates(learner, replays[name], 5, agent_cfg.gamma)
    best = {"qrkit": math.inf, "naive": math.inf}
    load = os.getloadavg()[0]
    for _ in range(repeats):
        best["naive"] = min(best["naive"], time_updates(naive, replays["naive"], updates, agent_cfg.gamma))
        best["qrkit"] = min(best["qrkit"], time_updates(agent, replays["qrkit"], updates, agent_cfg.gamma))
    print(f"update: paper-literal agent ({agent_cfg.algo}, {agent_cfg.observation}, {agent_cfg.quantiles} quantiles, "
          f"dueling, double, PER, batch {agent_cfg.batch_size}) from a replay of {len(replays['qrkit'])} synthetic "
          f"transitions; {updates} updates (sample + update + priorities) per round, best of {repeats} rounds; "
          f"{torch.get_num_threads()} torch threads; {machine_load(load, os.getloadavg()[0])}")
    print(f"  naive loss == qrkit loss on one batch: |difference| = {difference:.2e}")
    print("  naive: Adam(foreach=False), clip foreach=False, Python loop over the batch for target and loss; "
          "qrkit without its target cache")
    print(f"  naive update:      {1 / best['naive']:6.1f} updates/s")
    print(f"  qrkit Agent.update: {1 / best['qrkit']:6.1f} updates/s   (goal >= 20: "
          f"{verdict(1 / best['qrkit'] >= 20)})")
    print(f"  ratio qrkit / naive: {best['naive'] / best['qrkit']:.2f}")
    flops, peak = update_flops(agent, replays["qrkit"], agent_cfg.gamma), matmul_peak()
    print(f"  work: {flops / 1e9:.2f} GFLOP per update (torch.utils.flop_counter: convolutions, their backward and the "
          f"linear layers; the LSTM uncounted); float32 matmul peak here {peak / 1e9:.0f} GFLOP/s "
          f"({torch.get_num_threads()} threads, 2048x2048, best of 10) → at most {peak / flops:.0f} updates/s; "
          f"qrkit's update runs at {flops / best['qrkit'] / peak:.0%} of that peak")


def update_flops(agent: Agent, replay: ReplayBuffer, gamma: float) -> float:
    """Floating-point operations of one `Agent.update`, counted on a copy (the agent is left as it was)."""
    from torch.utils.flop_counter import FlopCounterMode

    probe = copy.copy(agent)
    probe.online, probe.target = copy.deepcopy(agent.online), copy.deepcopy(agent.target)
    probe.optimizer = torch.optim.SGD(probe.online.parameters(), lr=0.0)
    with FlopCounterMode(display=False) as counter:
        probe.update(replay.sample(32, beta=0.4, rng=np.random.default_rng(2)), gamma)
    return float(counter.get_total_flops())


def matmul_peak(size: int = 2048, calls: int = 10) -> float:
    """FLOP/s of this process's best float32 matmul: the ceiling any network's update runs under here."""
    x = torch.randn(size, size)
    x @ x  # warm-up
    best = math.inf
    for _ in range(calls):
        start = time.perf_counter()
        x @ x
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best


# =============================================================================================
# 3. dataset -> replay prefill vs plain mcap iteration
# =============================================================================================


def time_read_episodes(files: list[Path]) -> float:
    """The decoding part of prefill alone: read_episode over the topics it reads."""
    from qrkit.log.reader import TRANSITION_TOPICS, read_episode

    start = time.perf_counter()
    for path in files:
        read_episode(path, TRANSITION_TOPICS)
    return time.perf_counter() - start


def time_prefill(root: Path, sim: SimConfig, observation: str) -> tuple[float, int]:
    from qrkit.train.prefill import prefill

    agent_cfg = AgentConfig(observation=observation)  # paper: 40000 transitions, PER
    replay = build_replay(agent_cfg, sim, seed=0)  # allocation outside the timing (pages are not touched yet)
    start = time.perf_counter()
    added = prefill(replay, [root], sim)
    return time.perf_counter() - start, added


def bench_prefill(episodes: int, repeats: int) -> None:
    from qrkit.rollout.record import record_dataset

    sim = preset("paper")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "dataset"
        rows = record_dataset(root, sim, episodes=episodes, seed=0, policy="scripted")
        files = sorted((root / "data").glob("*.mcap"))
        transitions = sum(row["steps"] for row in rows)
        best = {"mcap": math.inf, "read": math.inf, "camera+lidar": math.inf, "lidar": math.inf}
        for _ in range(repeats):
            seconds, messages = time_plain_read(files)
            best["mcap"] = min(best["mcap"], seconds / transitions)  # per transition's messages
            best["read"] = min(best["read"], time_read_episodes(files) / transitions)
            for observation in ("camera+lidar", "lidar"):
                seconds, added = time_prefill(root, sim, observation)
                if added != transitions:
                    raise RuntimeError(f"prefill added {added} transitions, the dataset has {transitions}")
                best[observation] = min(best[observation], seconds / added)
        size = sum(p.stat().st_size for p in files)
    print(f"prefill: paper preset, {episodes} scripted episodes, {transitions} transitions, {messages} messages, "
          f"{size / 1e6:.1f} MB; best of {repeats} rounds")
    print(f"  plain mcap iteration:         {1 / best['mcap']:8.0f} transitions/s")
    for observation, name in (("camera+lidar", "camera+lidar (frames)"), ("lidar", "lidar only          ")):
        ratio = best["mcap"] / best[observation]
        print(f"  prefill, {name}: {1 / best[observation]:8.0f} transitions/s   ratio prefill / mcap: "
              f"{ratio:.2f}  (goal >= 0.7: {verdict(ratio >= 0.7)})")
    rest = {key: 1e6 * (best[key] - best["read"]) for key in ("camera+lidar", "lidar")}
    print(f"  parts: read_episode(TRANSITION_TOPICS) alone {1 / best['read']:.0f} transitions/s (µs each: mcap "
          f"{1e6 * best['mcap']:.1f}, read {1e6 * best['read']:.1f}); the rest of prefill (add_episode, dataset "
          f"info and rows) {rest['camera+lidar']:.1f} µs with frames, {rest['lidar']:.1f} lidar only")


# =============================================================================================
# 4. replay memory: in a fresh interpreter so the process peak is the replay's
# =============================================================================================


def bench_memory(quick: bool) -> None:
    script = Path(__file__).with_name("bench_replay_memory.py")
    command = [sys.executable, str(script)] + (["--capacity", "4000"] if quick else [])
    sys.stdout.flush()  # the child writes to the same stream
    subprocess.run(command, check=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", default=",".join(BENCHES), help=f"comma-separated subset of {','.join(BENCHES)}")
    parser.add_argument("--repeats", type=int, default=None, help="alternating rounds; the best of each is kept")
    parser.add_argument("--train-steps", type=int, default=600, help="timed env steps per training-loop run")
    parser.add_argument("--updates", type=int, default=150, help="timed updates per round")
    parser.add_argument("--replay-transitions", type=int, default=4000, help="update bench replay size")
    parser.add_argument("--episodes", type=int, default=10, help="recorded episodes for the prefill bench")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's own)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, one round: a smoke run")
    parser.add_argument("--variants", default=";".join(TRAIN_VARIANTS),
                        help="semicolon-separated training-loop rows (default: all): " + "; ".join(TRAIN_VARIANTS))
    args = parser.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # each result as soon as it is measured
    if args.threads:
        torch.set_num_threads(args.threads)
    chosen = [name.strip() for name in args.only.split(",") if name.strip()]
    unknown = set(chosen) - set(BENCHES)
    if unknown:
        parser.error(f"unknown benchmark(s) {', '.join(sorted(unknown))} (choose from {', '.join(BENCHES)})")
    if args.quick:
        args.train_steps, args.updates, args.replay_transitions, args.episodes = 50, 5, 500, 2
    repeats = args.repeats or (1 if args.quick else 2)
    variants = [name.strip() for name in args.variants.split(";") if name.strip()]
    if set(variants) - set(TRAIN_VARIANTS):
        parser.error(f"unknown variant(s) {', '.join(sorted(set(variants) - set(TRAIN_VARIANTS)))}")
    if "train" in chosen:
        bench_train(args.train_steps, repeats, args.threads, variants)
    if "update" in chosen:
        bench_update(args.updates, repeats, args.replay_transitions)
    if "prefill" in chosen:
        bench_prefill(args.episodes, args.repeats or (1 if args.quick else 15))  # ~0.1 s a round
    if "memory" in chosen:
        bench_memory(args.quick)


if __name__ == "__main__":
    main()

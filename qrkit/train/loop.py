"""The training loop, top to bottom (CleanRL style): live ε-greedy in the sim, or offline from logs."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import time
from collections import deque
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from qrkit.agents.agent import Agent, build_replay
from qrkit.agents.checkpoint import CheckpointError
from qrkit.agents.replay import Batch, ReplayBuffer
from qrkit.errors import QrkitError
from qrkit.kernels import check_precision, check_reproducible, machine
from qrkit.log.recorder import DatasetAppender, EpisodeFile
from qrkit.malloc import keep_freed_memory
from qrkit.numbers import is_count
from qrkit.provenance import provenance
from qrkit.seeding import pack_generator, train_episode_seed, unpack_generator
from qrkit.sim import OUTCOMES, NavEnv
from qrkit.train.config import MAX_EVALUATIONS, TrainConfig
from qrkit.train.prefill import LoggedData, logged_data, prefill, replay_of
from qrkit.train.run import RUN_CONFIG, Metrics, RunDir, read_settings, settings_of


def linear(start: float, end: float, progress: float) -> float:
    return start + (end - start) * min(max(progress, 0.0), 1.0)


def train(
    run_dir: str | Path,
    config: TrainConfig,
    *,
    seed: int = 0,
    datasets: Sequence[str | Path] = (),
    offline: bool = False,
    validation: Sequence[str | Path] = (),
    resume: bool = False,
    overwrite: bool = False,
    record_dir: str | Path | None = None,
    device: str = "cpu",
    on_progress: Callable[[dict[str, Any]], None] | None = None,
    on_note: Callable[[str], None] | None = None,
) -> Trained:
    """Train to `config.steps` env steps (offline: gradient updates); returns the final state.

    With `validation` (held-out logs, e.g. `qrkit dataset split`'s val part), every evaluation (`eval_every`) also
    writes a row of kind 'held_out': TD error, action agreement and initial-state value on them, the signals of
    learning that need no sim.

    With `record_dir`, every live episode is also written there as a dataset (`qrkit record`'s
    format), so a run's experience can be shared and trained from. The run folder is locked while
    training; `on_note` hears what resuming had to do (fall back past a damaged checkpoint).
    """
    cfg = config
    names = [str(Path(d)) for d in datasets]
    if offline and not datasets:
        raise QrkitError("--offline trains from logs alone: give at least one --dataset")
    if offline and record_dir is not None:
        raise QrkitError("--record logs live episodes; --offline has none")
    record_dir = None if record_dir is None else str(Path(record_dir))
    if cfg.reproducible:
        check_reproducible()
    if resume and overwrite:
        raise QrkitError("--resume continues a run, --overwrite replaces it: give one")
    if cfg.eval_episodes:  # the evaluation acts on the CPU in the training's precision: say so now, not hours in
        check_precision(cfg.agent.precision, "cpu")
    if not offline and cfg.agent.objective == "bc":
        raise QrkitError("agent.objective bc clones the logged actions: train it with --offline and --dataset")
    held_out_names = [str(Path(d)) for d in validation]
    both = [name for name in held_out_names if Path(name).resolve() in {Path(d).resolve() for d in names}]
    if both:
        raise QrkitError(f"{both[0]}: given as --dataset and as --validation; the held-out signals need logs the "
                         "agent does not train on (qrkit dataset split)")
    if held_out_names and cfg.steps // cfg.eval_every > MAX_EVALUATIONS:
        raise QrkitError(f"eval_every: {cfg.steps // cfg.eval_every} held-out evaluations over {cfg.steps} steps "
                         f"(at most {MAX_EVALUATIONS}); raise it")
    recorded = _recorded_data(Path(run_dir)) if resume else None
    replay, data = _replay(cfg, names, offline, seed, on_note, resume=resume, recorded=recorded)
    held_out = _held_out(cfg, held_out_names, seed)
    run = RunDir(run_dir)
    with run.locked():
        run.start(settings_of(cfg, seed=seed, datasets=names, offline=offline, record=record_dir,
                              validation=held_out_names), resume=resume,
                  overwrite=overwrite, machine=machine(), data=None if data is None else data.to_dict())
        keep_freed_memory()  # each update's tensors reuse the last one's memory instead of faulting in anew
        learner = Trained(TrainState(), Agent(cfg.agent, cfg.sim, device=device, seed=seed), replay,
                          np.random.default_rng([seed, 1]))
        # a checkpoint that does not fit this run (tampered tensors, NaN weights) is passed over like a damaged one
        metrics_bytes = (run.load_last(lambda checkpoint: _restore(checkpoint, learner, cfg), on_note) if resume
                         else None)
        return _train(run, cfg, learner, metrics_bytes, seed=seed, datasets=names, offline=offline, resume=resume,
                      record_dir=record_dir, held_out=held_out, on_progress=on_progress)


def _replay(cfg: TrainConfig, names: list[str], offline: bool, seed: int, on_note: Callable[[str], None] | None,
            *, resume: bool, recorded: dict[str, Any] | None) -> tuple[ReplayBuffer, LoggedData | None]:
    """The run's replay, and what its logs hold: all of them offline; live, the replay keeps the newest
    `replay_size` of them (it is a ring), and a note says so. A resumed run needs the logs it started from
    (`recorded`, config.json's `data`)."""
    data = (logged_data(names, cfg.sim, cfg.agent.sensors, None if offline else cfg.agent.replay_size) if names
            else None)
    if resume and data is not None:
        if recorded is None:  # started before qrkit recorded its logs, when every replay was agent.replay_size
            return build_replay(cfg.agent, cfg.sim, seed=seed), None
        if recorded != data.to_dict():
            raise QrkitError(f"{', '.join(names)}: not the logs the run started from ({recorded.get('transitions')!r} "
                             f"transitions in {recorded.get('episodes')!r} episodes then, {data.transitions} in "
                             f"{data.episodes} now); resume from those, or start a new run")
    elif data is not None and data.kept < data.transitions and on_note is not None:
        on_note(f"note: the replay (agent.replay_size {cfg.agent.replay_size}) keeps the newest {data.kept} of the "
                f"{data.transitions} transitions in {', '.join(names)}")
    if offline and data is not None and data.transitions < cfg.agent.batch_size:
        raise QrkitError(f"{', '.join(names)}: {data.transitions} transitions, fewer than a batch of "
                         f"{cfg.agent.batch_size}: no update could be made")
    return build_replay(cfg.agent, cfg.sim, seed=seed, capacity=data.observations if offline and data else None), data


def _recorded_data(root: Path) -> dict[str, Any] | None:
    """config.json's record of a run's logs, if the run folder has one (`RunDir.start` refuses what is not a run)."""
    path = root / RUN_CONFIG
    return read_settings(path).get("data") if path.is_file() and not path.is_symlink() else None


MAX_HELD_OUT = 2048
"""The held-out transitions each evaluation reads (drawn once, uniformly, from the --validation logs)."""


def _held_out(cfg: TrainConfig, names: list[str], seed: int) -> Batch | None:
    """Up to MAX_HELD_OUT transitions of the --validation logs, the same at every evaluation and on resume."""
    if not names:
        return None
    replay = replay_of(names, cfg.agent, cfg.sim, seed)
    return replay.sample_uniform(MAX_HELD_OUT, np.random.default_rng([seed, HELD_OUT_STREAM]))


HELD_OUT_STREAM = 2
"""The held-out draw's generator is seeded with (seed, HELD_OUT_STREAM); exploration's is (seed, 1)."""


@dataclass
class TrainState:
    """The loop's counters, saved in every checkpoint beside the agent, the replay and the RNGs."""

    step: int = 0
    updates: int = 0
    episodes: int = 0
    prefilled: int = 0
    """Transitions the replay was prefilled with from --dataset logs."""
    episode_actions: list[int] = field(default_factory=list)
    """The actions of the episode in flight: a resumed run replays them to reach its env state."""
    recent: deque[str] = field(default_factory=lambda: deque(maxlen=100))
    """The last 100 episode outcomes, for the success and collision rates."""
    # The logged loss is the mean over the updates since the last row: one batch's loss swings by
    # orders of magnitude under PER. The partial sums ride in checkpoints, so resumed rows match.
    loss_sum: float = 0.0
    loss_count: int = 0
    q_sum: float = 0.0
    """The sum of the updates' mean Q(s, a) since the last row (over `loss_count` updates)."""
    q_above: int = 0
    """The sampled rows since the last row whose Q(s, a) exceeded the return bound."""

    @classmethod
    def from_checkpoint(cls, checkpoint: dict[str, Any]) -> TrainState:
        return cls(step=checkpoint["step"], updates=checkpoint["updates"], episodes=checkpoint["episodes"],
                   prefilled=checkpoint["prefilled"], episode_actions=checkpoint["episode_actions"].tolist(),
                   recent=deque(checkpoint["recent_outcomes"], maxlen=100),
                   # checkpoints from before the mean start the interval afresh
                   loss_sum=checkpoint.get("loss_sum", 0.0), loss_count=checkpoint.get("loss_count", 0),
                   q_sum=checkpoint.get("q_sum", 0.0), q_above=checkpoint.get("q_above", 0))


@dataclass
class Trained:
    """What `train` ends with: the counters, the agent, its replay and the exploration RNG."""

    state: TrainState
    agent: Agent
    replay: ReplayBuffer
    explore: np.random.Generator


def _train(run: RunDir, cfg: TrainConfig, learner: Trained, metrics_bytes: int | None, *,
           seed: int, datasets: list[str], offline: bool, resume: bool, record_dir: str | None,
           held_out: Batch | None, on_progress: Callable[[dict[str, Any]], None] | None) -> Trained:
    """Set up from where the run had got to (`metrics_bytes` None: a fresh run), then the live or the offline loop."""
    if metrics_bytes is None:  # a fresh run (or one resumed before its first checkpoint)
        learner.state = TrainState(prefilled=prefill(learner.replay, datasets, cfg.sim))
    # A run resumed before its first checkpoint starts afresh: the rows it had logged go too.
    metrics = Metrics(run.metrics_path, keep_bytes=metrics_bytes or 0)
    try:
        steps = _Steps(run, cfg, learner, metrics, seed, held_out, on_progress)
        if offline:
            _offline(steps)
        else:
            _live(steps, NavEnv(cfg.sim), None if record_dir is None else
                  _EpisodeLog(record_dir, cfg, seed, resume, learner.state.episodes), fresh=metrics_bytes is None)
    finally:
        metrics.close()
    return learner


def _offline(steps: _Steps) -> None:
    """Gradient updates from the replay alone (prefilled from logs), one per step of the budget."""
    state = steps.learner.state
    while state.step < steps.cfg.steps:
        state.step += 1
        steps.learn_and_report(state.step, learning=True, epsilon=None)


def _live(steps: _Steps, env: NavEnv, log: _EpisodeLog | None, *, fresh: bool) -> None:
    """ε-greedy in the sim: act, store the transition (and log it), then learn and report; episodes as they end."""
    cfg, state, agent, replay = steps.cfg.agent, steps.learner.state, steps.learner.agent, steps.learner.replay
    try:
        observation, episode_return = _enter_episode(env, state, steps.seed, replay, log, fresh=fresh)
        steps.started = time.perf_counter()  # the rate counts steps, not the resumed episode's replay
        while state.step < steps.cfg.steps:
            step = state.step
            epsilon = linear(cfg.epsilon_start, cfg.epsilon_final, step / cfg.epsilon_decay_steps)
            action = agent.act(observation, epsilon, steps.learner.explore)
            observation, reward, terminated, truncated, info = env.step(action)
            replay.add(action, reward, observation, terminated)
            state.episode_actions.append(action)
            episode_return += reward
            if log is not None:
                log.write(env)
            if terminated or truncated:
                state.recent.append(info["outcome"])
                steps.metrics.write({"kind": "episode", "step": step + 1, "episode": state.episodes,
                                     "return": episode_return, "outcome": info["outcome"], "steps": info["step"],
                                     "path_length": info["path_length"], "success": info["outcome"] == "success",
                                     "collision": info["outcome"] == "collision", "epsilon": epsilon})
                state.episodes += 1
                state.episode_actions = []
                if log is not None:
                    log.end()
                observation, episode_return = _enter_episode(env, state, steps.seed, replay, log, fresh=True)
            state.step = step + 1
            steps.learn_and_report(state.step, learning=state.step >= cfg.learning_starts, epsilon=epsilon)
        if log is not None:
            log.discard()  # the episode in flight when the budget ran out is incomplete
    finally:
        if log is not None:
            log.close()
        env.close()


class _Steps:
    """What every step does after acting, in the live loop and the offline one alike: learn (an update every
    `train_freq` steps, the target copied every `target_update`), a metrics row every `log_every`, a
    checkpoint every `checkpoint_every`."""

    def __init__(self, run: RunDir, cfg: TrainConfig, learner: Trained, metrics: Metrics, seed: int,
                 held_out: Batch | None, on_progress: Callable[[dict[str, Any]], None] | None):
        self.run, self.cfg, self.learner, self.metrics, self.seed, self.held_out, self.on_progress = (
            run, cfg, learner, metrics, seed, held_out, on_progress)
        self.started, self.started_step = time.perf_counter(), learner.state.step
        self.batch: Batch | None = None  # the interval's last update's, which its row's network health is measured on

    def learn_and_report(self, step: int, *, learning: bool, epsilon: float | None) -> None:
        cfg, state, agent, replay = self.cfg.agent, self.learner.state, self.learner.agent, self.learner.replay
        if learning and step % cfg.train_freq == 0 and len(replay) >= cfg.batch_size:
            # eq. 9's exponent (the paper writes 0.4 + 0.6/N), read as beta annealed 0.4 → 1
            beta = linear(cfg.per_beta_start, 1.0, step / self.cfg.steps)
            self.batch = replay.sample(cfg.batch_size, beta)
            update = agent.update(self.batch, cfg.gamma)
            state.loss_sum, state.loss_count = state.loss_sum + update.loss, state.loss_count + 1
            state.q_sum += update.q_mean
            state.q_above += update.q_above
            replay.update_priorities(self.batch.indices, update.priorities)
            state.updates += 1
        if step % cfg.target_update == 0:
            agent.sync_target()
        if step % self.cfg.log_every == 0 or step == self.cfg.steps:
            self._row(step, epsilon)
        # before the checkpoint, so that the row is in the metrics it keeps and a resumed run never evaluates twice
        if step % self.cfg.eval_every == 0 or step == self.cfg.steps:
            if self.cfg.eval_episodes:
                self._evaluate(step)
            if self.held_out is not None:
                self._held_out_row(step)
        if step % self.cfg.checkpoint_every == 0 or step == self.cfg.steps:
            self.run.save(step, _checkpoint(self.cfg, self.seed, state, agent, replay, self.learner.explore,
                                            self.metrics), keep=self.cfg.keep_checkpoints)

    def _row(self, step: int, epsilon: float | None) -> None:
        cfg, state, agent = self.cfg.agent, self.learner.state, self.learner.agent
        elapsed = time.perf_counter() - self.started
        row = {"kind": "train", "step": step, "updates": state.updates,
               "loss": state.loss_sum / state.loss_count if state.loss_count else float("nan"),
               "q_mean": state.q_sum / state.loss_count if state.loss_count else float("nan"),
               "steps_per_s": (step - self.started_step) / max(elapsed, 1e-9),
               "success_rate": _rate(state.recent, "success"),
               "collision_rate": _rate(state.recent, "collision"),
               # the instruments: Q against the bound, each extractor's features, the head's units
               "q_bound": None if agent.bound is None else agent.bound.task_max,
               "q_above_bound": state.q_above / (state.loss_count * cfg.batch_size)
               if state.loss_count and agent.bound is not None else None}
        if self.batch is not None:  # this interval's last update's
            row.update(agent.health(self.batch))
            self.batch = None
        if epsilon is not None:
            row["epsilon"] = epsilon
        state.loss_sum, state.loss_count, state.q_sum, state.q_above = 0.0, 0, 0.0, 0
        self._emit(row)

    def _emit(self, row: dict[str, Any]) -> None:
        """A metrics row, written and shown."""
        self.metrics.write(row)
        if self.on_progress is not None:
            self.on_progress(row)

    def _evaluate(self, step: int) -> None:
        """The online network, greedy, on `eval_episodes` held-out worlds: a metrics row of kind 'eval'. It draws on
        no training RNG, so a run trains the same numbers with or without it."""
        from qrkit.eval import evaluate, summarize
        from qrkit.rollout.checkpoint_policy import NetworkPolicy

        cfg, agent = self.cfg, self.learner.agent
        policy = NetworkPolicy(copy.deepcopy(agent.online).cpu().eval(), name=f"{self.run.root} at step {step}",
                               algo=cfg.agent.algo, step=step, precision=cfg.agent.precision)
        [evaluation] = evaluate(cfg.sim, [policy], cfg.eval_episodes, cfg.eval_seed)
        aggregate = summarize(evaluation.evaluated)
        row = {"kind": "eval", "step": step, "updates": self.learner.state.updates, "seed": cfg.eval_seed,
               **{key: value for key, value in dataclasses.asdict(aggregate).items() if key != "rounds"}}
        self._emit(row)

    def _held_out_row(self, step: int) -> None:
        """The signals on the --validation logs (`Agent.held_out`): a metrics row of kind 'held_out'."""
        assert self.held_out is not None
        signals = self.learner.agent.held_out(self.held_out, self.cfg.agent.gamma)
        row = {"kind": "held_out", "step": step, "updates": self.learner.state.updates,
               "transitions": len(self.held_out), **signals._asdict()}
        self._emit(row)


def _restore(checkpoint: dict[str, Any], learner: Trained, cfg: TrainConfig) -> int:
    """Load a checkpoint into the learner (agent, replay, RNGs, counters); the metrics bytes it had logged.
    Anything in it that does not fit the run (a missing, extra, wrong-shaped or non-finite tensor, a counter
    that is no count or beyond the run, an action outside the task's) is one CheckpointError line."""
    try:
        state = TrainState.from_checkpoint(checkpoint)
        _check_state(state, cfg, checkpoint["replay"]["actions"])
        learner.agent.load_state_dict(checkpoint["agent"])
        learner.replay.load_state_dict(checkpoint["replay"])
        learner.explore.bit_generator.state = unpack_generator(checkpoint["explore_rng"].numpy())
        torch.set_rng_state(checkpoint["torch_rng"])
        metrics_bytes = checkpoint["metrics_bytes"]  # checked by Metrics, against the file
    except CheckpointError as exc:
        raise CheckpointError(f"does not fit this run ({exc})") from None
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError) as exc:
        reason = f"no {exc}" if isinstance(exc, KeyError) else str(exc).split("\n")[0][:160]
        raise CheckpointError(f"does not fit this run ({type(exc).__name__}: {reason})") from None
    learner.state = state
    return metrics_bytes


def _check_state(state: TrainState, cfg: TrainConfig, replay_actions: Any) -> None:
    """The loop's counters as a run of `cfg` can have them: counts within its budget, finite sums, the episode in
    flight shorter than an episode, outcomes and actions the task has."""
    counters = {"step": state.step, "updates": state.updates, "episodes": state.episodes,
                "prefilled": state.prefilled, "loss_count": state.loss_count, "q_above": state.q_above}
    wrong = [name for name, value in counters.items() if not is_count(value) or value > 2**62]
    if wrong:
        raise CheckpointError(f"{wrong[0]} is not a count")
    if state.step > cfg.steps or state.updates > state.step or state.episodes > state.step + 1:
        raise CheckpointError(f"step {state.step}, {state.updates} updates and {state.episodes} episodes do not fit "
                              f"a budget of {cfg.steps} steps")
    sums = (state.loss_sum, state.q_sum)
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in sums):
        raise CheckpointError("the interval's loss or Q sum is not a finite number")
    actions = len(cfg.sim.robot.actions)
    flight = state.episode_actions
    if len(flight) >= cfg.sim.episode.max_steps or not all(is_count(a) and a < actions for a in flight):
        raise CheckpointError(f"the episode in flight is not up to {cfg.sim.episode.max_steps - 1} of the task's "
                              f"{actions} actions")
    if not all(isinstance(outcome, str) and outcome in OUTCOMES for outcome in state.recent):
        raise CheckpointError("the recent outcomes are not outcomes")
    stored = np.asarray(replay_actions)
    if stored.size and not (np.issubdtype(stored.dtype, np.integer) and stored.min() >= -1 and stored.max() < actions):
        raise CheckpointError(f"the replay holds actions outside the task's {actions} (and -1 at episode starts)")


def _enter_episode(env: NavEnv, state: TrainState, seed: int, replay: ReplayBuffer, log: _EpisodeLog | None, *,
                   fresh: bool) -> tuple[dict[str, np.ndarray], float]:
    """Reset to episode `state.episodes`: a `fresh` one starts its replay episode; a resumed one replays
    the actions it had taken (already in the replay). The observation and the return so far."""
    observation, _ = env.reset(seed=train_episode_seed(seed, state.episodes))
    if log is not None:
        log.begin(env, state.episodes)
    if fresh:
        replay.start_episode(observation)
    episode_return = 0.0
    for action in state.episode_actions:
        observation, reward, *_ = env.step(action)
        episode_return += reward
        if log is not None:
            log.write(env)
    return observation, episode_return


def _checkpoint(cfg: TrainConfig, seed: int, state: TrainState, agent: Agent, replay: ReplayBuffer,
                explore: np.random.Generator, metrics: Metrics) -> dict[str, Any]:
    return {
        "config": json.dumps(cfg.to_dict(), sort_keys=True), "seed": seed, "step": state.step,
        "updates": state.updates, "episodes": state.episodes, "prefilled": state.prefilled,
        "episode_actions": torch.tensor(state.episode_actions, dtype=torch.int64),
        "agent": agent.state_dict(), "replay": replay.state_dict(),
        "explore_rng": pack_generator(explore), "torch_rng": torch.get_rng_state(),
        "recent_outcomes": list(state.recent), "metrics_bytes": metrics.flush(),
        "loss_sum": state.loss_sum, "loss_count": state.loss_count, "q_sum": state.q_sum, "q_above": state.q_above,
        "machine": json.dumps(machine(), sort_keys=True),  # where this checkpoint was computed
    }


class _EpisodeLog:
    """Live episodes → a dataset folder; a resumed run keeps the episodes its checkpoint had seen."""

    def __init__(self, root: str, config: TrainConfig, seed: int, resume: bool, episodes_done: int):
        self._root, self._sim, self._seed, self._stamp = root, config.sim, seed, provenance()
        recording = {"seed": seed, "policy": f"qrkit train {config.agent.algo} (epsilon-greedy)"}
        self._index = DatasetAppender(root, config.sim, recording, self._stamp, resume=resume, overwrite=False,
                                      keep_rows=episodes_done if resume else None)
        self._file: EpisodeFile | None = None

    def begin(self, env: NavEnv, episode: int) -> None:
        assert env.world is not None and env.last_record is not None  # after reset()
        self._file = EpisodeFile(self._root, episode, train_episode_seed(self._seed, episode), self._sim, env.world,
                                 self._stamp)
        self._file.write(env.last_record)

    def write(self, env: NavEnv) -> None:
        assert self._file is not None and env.last_record is not None  # within begin() … end()
        self._file.write(env.last_record)

    def end(self) -> None:
        assert self._file is not None
        self._index.append(self._file.close())
        self._file = None

    def discard(self) -> None:
        if self._file is not None:
            self._file.discard()
            self._file = None

    def close(self) -> None:
        self._index.close()


def _rate(outcomes: Collection[str], name: str) -> float | None:
    return sum(o == name for o in outcomes) / len(outcomes) if outcomes else None

"""Replay memory: each observation stored once, frame stacks rebuilt by index, optional proportional PER.

## Layout
One ring of M slots holds per-step observations, an array per observation key (`ObservationSpec`;
the agent's: the camera's frame uint8 (H, W), the scan, the goal), and each slot's step in its
episode (0 = the observation after reset). The transition t = (o_t, a_t, r_t, o_{t+1}, terminated_t)
lives in the slot of its *next* observation o_{t+1}: that slot also holds a_t, r_t and terminated_t,
and o_t is the slot before it. A slot with step 0 starts an episode and is no transition. A
transition's index (what `sample` returns and `update_priorities` takes) is its slot.

A stacked key (the camera's) holds one frame per slot, the newest of the env's stack. The stack of
the observation in slot k with step s is slots k − min(j, s) for j = S−1 … 0 (oldest first):
positions before the episode's first observation repeat that observation, exactly as `NavEnv`
stacks after reset, so a stack never reaches into another episode.

## Overwriting
M = capacity + S (capacity + 1 without a stacked key). Only transitions whose next observation is
among the newest `capacity` observations are sampleable; the S older slots are a guard band holding the frames
those transitions' stacks may still need (a stack reaches at most S slots behind its next
observation). When observation n is written, the transition of observation n − capacity leaves the
window and its priority is set to 0, so a transition whose frames may be overwritten is never drawn.
Episode-start slots hold no transition, hence `len(buffer)` = transitions in the window <= capacity
(capacity minus the episode starts in the window).

## Priorities (Schaul et al. 2016, proportional variant)
The sum tree's leaf for slot k is p_k^α for a sampleable transition, 0 otherwise. New transitions
get the largest p^α seen so far (initially 1). Sampling is stratified: [0, Σp^α) is cut into B equal
segments with one uniform draw in each; weights w_i = (N·P(i))^−β / max_batch w. Without
prioritization the leaves are 1 and indices are drawn uniformly (i.i.d.) among the N transitions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from qrkit.agents.sumtree import SumTree
from qrkit.seeding import pack_generator, unpack_generator
from qrkit.sim.sensors import stack_lookback

STATE_FORMAT = 1
_CONFIG_INTS = ("capacity", "frame_stack", "prioritized")
_CONFIG_FLOATS = ("alpha", "priority_eps")
# Format 1 states from before per-key storage also hold frame_height, frame_width, scan_beams, goal_dim
# and use_frames; the arrays' shapes say as much, and loading ignores them.


@dataclass(frozen=True)
class ObservationSpec:
    """How the replay stores one observation key: an array of `shape` and `dtype` per slot.

    stacked: the env's observation is a stack of the last `frame_stack` of these arrays, oldest first
    (the camera's frames): a slot holds only the newest (`newest`), and `sample` rebuilds the stack.
    state_name: the array's name in `state_dict()`, the key itself by default.
    """

    shape: tuple[int, ...]
    dtype: type = np.float32
    stacked: bool = False
    state_name: str | None = None

    def newest(self, value: np.ndarray) -> np.ndarray:
        """What a slot stores of the env's observation under this key."""
        return value[-1] if self.stacked else value

    def check(self, key: str, value: np.ndarray, leading: tuple[int, ...] = ()) -> np.ndarray:
        """`value` as an array of `leading + shape`; an integer key (a frame) takes only its own dtype."""
        value = np.asarray(value)
        dtype = np.dtype(self.dtype)
        kind_ok = value.dtype == dtype if dtype.kind in "biu" else value.dtype.kind in "biuf"
        if not kind_ok or value.shape != (*leading, *self.shape):
            raise ValueError(f"observation {key!r} must be {dtype} {(*leading, *self.shape)}, got "
                             f"{value.dtype} {value.shape}")
        return value


@dataclass
class Batch:
    """A sampled batch; all arrays are fresh copies (not views of the buffer)."""

    indices: np.ndarray  # (B,) int64, transition slots for update_priorities
    next_serial: np.ndarray  # (B,) int64, the write number of o_{t+1}: unique over the buffer's life, it names s′
    observation: dict[str, np.ndarray]  # s by key, as NavEnv names them: a stacked key (B, S, ...) oldest first
    action: np.ndarray  # (B,) int64
    reward: np.ndarray  # (B,) float32
    next_observation: dict[str, np.ndarray]  # s′, keyed as `observation`
    terminated: np.ndarray  # (B,) float32: 1.0 where o_{t+1} is terminal (no bootstrap)
    weights: np.ndarray  # (B,) float32 importance weights, max 1 (all 1 when uniform)
    first: np.ndarray  # (B,) bool: s is its episode's first observation (the state after reset)

    def __len__(self) -> int:
        return len(self.indices)

    def rows(self, part: slice) -> Batch:
        """Rows `part` of every array."""
        def cut(value: Any) -> Any:
            return {key: array[part] for key, array in value.items()} if isinstance(value, dict) else value[part]

        return dataclasses.replace(self, **{f.name: cut(getattr(self, f.name)) for f in dataclasses.fields(self)})


class ReplayBuffer:
    """Ring of observations + transitions with proportional prioritized (or uniform) sampling.

    observations: the stored keys and how (`ObservationSpec`); frame_stack: S, the length of a stacked
    key's stacks.
    """

    def __init__(
        self,
        capacity: int,
        observations: Mapping[str, ObservationSpec],
        frame_stack: int = 4,
        prioritized: bool = True,
        alpha: float = 0.6,
        priority_eps: float = 1e-6,
        seed: int = 0,
    ):
        self.capacity = int(capacity)
        self.observations = dict(observations)
        self.frame_stack = int(frame_stack)
        self.prioritized = bool(prioritized)
        self.alpha = float(alpha)
        self.priority_eps = float(priority_eps)
        if self.capacity < 1 or self.frame_stack < 1:
            raise ValueError("capacity and frame_stack must be >= 1")
        if any(min(spec.shape, default=1) < 1 for spec in self.observations.values()):
            raise ValueError("observation shapes must be >= 1")
        if not self.alpha >= 0 or not self.priority_eps > 0:
            raise ValueError(f"need alpha >= 0 and priority_eps > 0, got {self.alpha}, {self.priority_eps}")
        self.slots = _slots(self.capacity, self.observations, self.frame_stack)
        m = self.slots
        self._observations: dict[str, np.ndarray] = {key: np.zeros((m, *spec.shape), spec.dtype)
                                                     for key, spec in self.observations.items()}
        self._steps = np.zeros(m, np.int64)  # step of the slot's observation in its episode
        self._actions = np.zeros(m, np.int64)  # a_t of the transition ending here (-1 at episode starts)
        self._rewards = np.zeros(m, np.float32)
        self._terminated = np.zeros(m, np.bool_)
        self._tree = SumTree(m)
        self._count = 0  # observations written so far; the next goes to slot count % M
        self._size = 0  # sampleable transitions
        self._episode_step = -1  # step of the open episode's latest observation; -1: none open
        self._max_priority = 1.0  # largest p^α so far
        self._rng = np.random.Generator(np.random.PCG64(seed))

    # -- adding ------------------------------------------------------------------------------------

    def __len__(self) -> int:
        return self._size

    def start_episode(self, observation: Mapping[str, np.ndarray]) -> None:
        """Record the observation after reset, NavEnv's dict (an open episode just ends: truncation)."""
        self._write(observation, step=0, action=-1, reward=0.0, terminated=False)
        self._episode_step = 0

    def add(self, action: int, reward: float, observation: Mapping[str, np.ndarray], terminated: bool) -> int:
        """Record a_t, r_t, terminated_t and o_{t+1} (NavEnv's dict; keys not stored are ignored) → the
        transition's index."""
        if self._episode_step < 0:
            raise RuntimeError("no open episode: call start_episode() after reset and after a terminal step")
        step = self._episode_step + 1
        slot = self._write(observation, step=step, action=action, reward=reward, terminated=terminated)
        self._episode_step = -1 if terminated else step
        return slot

    def add_episode(self, observations: Mapping[str, np.ndarray], actions: np.ndarray, rewards: np.ndarray,
                    terminated: np.ndarray) -> None:
        """A whole episode at once: o_0..o_T (per key (T+1, ...), what the slots store: a stacked key's
        single frames) and T steps; the same state as start_episode + T × add."""
        actions = np.asarray(actions)
        rewards = np.asarray(rewards)
        terminated = np.asarray(terminated, dtype=np.bool_)
        steps = actions.shape[0] if actions.ndim == 1 else -1
        if steps < 0 or rewards.shape != (steps,) or terminated.shape != (steps,):
            raise ValueError("add_episode needs actions, rewards, terminated (T,)")
        arrays = {key: spec.check(key, _value(observations, key), (steps + 1,))
                  for key, spec in self.observations.items()}
        if terminated[:-1].any():
            raise ValueError("only an episode's last step can be terminal")
        m, n0 = self.slots, self._count
        n1 = n0 + steps + 1
        first = max(0, steps + 1 - m)  # observations before this one would be overwritten by this call
        slots = (n0 + np.arange(first, steps + 1)) % m
        for key, array in arrays.items():
            self._observations[key][slots] = array[first:]
        self._steps[slots] = np.arange(first, steps + 1)
        self._actions[slots] = np.concatenate(([-1], actions.astype(np.int64)))[first:]
        self._rewards[slots] = np.concatenate(([0.0], rewards.astype(np.float32)))[first:]
        self._terminated[slots] = np.concatenate(([False], terminated))[first:]
        # Leaves as step-by-step adds leave them: transitions that left the window (and still own their
        # slot) → 0; new ones inside the window → the new-transition priority (0 at the episode start).
        left = np.arange(max(n0 - self.capacity, n1 - m, 0), max(n1 - self.capacity, 0))
        entered = np.arange(max(n0, n1 - self.capacity), n1)
        values = np.where(entered > n0, self._new_priority(), 0.0)
        self._tree.update(np.concatenate((left, entered)) % m, np.concatenate((np.zeros(len(left)), values)))
        self._count = n1
        window = np.arange(max(n1 - self.capacity, 0), n1) % m
        self._size = int(np.count_nonzero(self._steps[window] > 0))
        self._episode_step = -1 if steps and terminated[-1] else steps

    def _write(self, observation: Mapping[str, np.ndarray], *, step: int, action: int, reward: float,
               terminated: bool) -> int:
        values = {key: spec.check(key, spec.newest(np.asarray(_value(observation, key))))
                  for key, spec in self.observations.items()}
        n = self._count
        slot = n % self.slots
        for key, array in values.items():
            self._observations[key][slot] = array
        self._steps[slot] = step
        self._actions[slot] = action
        self._rewards[slot] = reward
        self._terminated[slot] = terminated
        value = self._new_priority() if step > 0 else 0.0
        self._size += step > 0
        leaving = n - self.capacity  # this observation's transition leaves the window now
        if leaving >= 0:
            out = leaving % self.slots
            self._size -= bool(self._steps[out] > 0)
            self._tree.update(np.array([slot, out]), np.array([value, 0.0]))
        else:
            self._tree.update(np.array([slot]), np.array([value]))
        self._count = n + 1
        return slot

    def _new_priority(self) -> float:
        return self._max_priority if self.prioritized else 1.0

    # -- sampling ----------------------------------------------------------------------------------

    def sample(self, batch_size: int, beta: float, rng: np.random.Generator | None = None) -> Batch:
        """B transitions (with replacement), β for the weights (annealed by the caller; unused when
        uniform); `rng` defaults to the buffer's own generator."""
        batch_size, beta = int(batch_size), float(beta)
        if batch_size < 1 or not beta >= 0:
            raise ValueError(f"need batch_size >= 1 and beta >= 0, got {batch_size}, {beta}")
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        rng = self._rng if rng is None else rng
        if self.prioritized:
            total = self._tree.total
            draws = (np.arange(batch_size) + rng.random(batch_size)) * (total / batch_size)  # stratified
            indices = self._tree.find(draws)
            probabilities = self._tree.get(indices) / total  # P(i) = p_i^α / Σ p^α
            weights = (self._size * probabilities) ** -beta  # (N · P(i))^−β
            weights = (weights / weights.max()).astype(np.float32)
        else:  # leaves are 1: the prefix sum of the r-th sampleable slot is exactly r
            indices = self._tree.find(rng.integers(0, self._size, batch_size) + 0.5)
            weights = np.ones(batch_size, np.float32)
        return self._gather(indices, weights)

    def sample_uniform(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """B distinct transitions drawn uniformly whatever the priorities (all of them where fewer are
        held): what the replay holds rather than what it trains on, for probes."""
        held = np.flatnonzero(self._sampleable(np.arange(self.slots)))
        if held.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        indices = np.sort(rng.choice(held, min(int(batch_size), held.size), replace=False))
        return self._gather(indices, np.ones(len(indices), np.float32))

    def _gather(self, indices: np.ndarray, weights: np.ndarray) -> Batch:
        steps = self._steps[indices]  # step of o_{t+1}, >= 1
        previous = (indices - 1) % self.slots  # slot of o_t, same episode
        observation, next_observation = {}, {}
        for key, array in self._observations.items():
            if self.observations[key].stacked:
                observation[key] = array[self._stack_slots(previous, steps - 1)]  # (B, S, ...)
                next_observation[key] = array[self._stack_slots(indices, steps)]
            else:
                observation[key], next_observation[key] = array[previous], array[indices]
        return Batch(
            indices=indices,
            next_serial=self._serials(indices),
            observation=observation,
            action=self._actions[indices],
            reward=self._rewards[indices],
            next_observation=next_observation,
            terminated=self._terminated[indices].astype(np.float32),
            weights=weights,
            first=steps == 1,
        )

    def _stack_slots(self, slots: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """(B,) observation slots and their episode steps → (B, S) frame slots, oldest first."""
        return (slots[:, None] - stack_lookback(self.frame_stack, steps)) % self.slots

    # -- priorities --------------------------------------------------------------------------------

    def update_priorities(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """p_i = (|priority_i| + eps)^α for sampled `indices` (e.g. |TD errors|); a no-op when uniform.

        Indices no longer sampleable (their transition left the window since it was sampled) are
        skipped, so a late update cannot revive a slot whose frames are gone.
        """
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        priorities = np.asarray(priorities, dtype=np.float64).reshape(-1)
        if indices.shape != priorities.shape:
            raise ValueError(f"{indices.size} indices but {priorities.size} priorities")
        if not np.all(np.isfinite(priorities)):
            raise ValueError("priorities must be finite")
        if not self.prioritized or indices.size == 0:
            return
        keep = self._sampleable(indices)
        values = (np.abs(priorities[keep]) + self.priority_eps) ** self.alpha
        self._tree.update(indices[keep], values)
        if values.size:
            self._max_priority = max(self._max_priority, float(values.max()))

    def priorities(self, indices: np.ndarray) -> np.ndarray:
        """The tree's p_i^α (float64) at `indices`; 0 where no sampleable transition is."""
        return self._tree.get(indices)

    @property
    def max_priority(self) -> float:
        """The p^α that new transitions get: the largest so far, initially 1."""
        return self._max_priority

    def _serials(self, indices: np.ndarray) -> np.ndarray:
        """The write number n of the observation now in each slot (slot = n mod M)."""
        return self._count - 1 - (self._count - 1 - indices) % self.slots

    def _sampleable(self, indices: np.ndarray) -> np.ndarray:
        if indices.size and (indices.min() < 0 or indices.max() >= self.slots):
            raise IndexError(f"index outside [0, {self.slots})")
        age = (self._count - 1 - indices) % self.slots  # 0 = the newest observation
        return (age < min(self._count, self.capacity)) & (self._steps[indices] > 0)

    # -- size and checkpoints ----------------------------------------------------------------------

    @property
    def nbytes(self) -> int:
        """Bytes held by the storage arrays (ring and sum tree)."""
        return sum(array.nbytes for array in self._arrays().values()) + self._tree.nbytes

    def _arrays(self) -> dict[str, np.ndarray]:
        arrays = {spec.state_name or key: self._observations[key] for key, spec in self.observations.items()}
        arrays.update(steps=self._steps, actions=self._actions, rewards=self._rewards, terminated=self._terminated)
        return arrays

    def state_dict(self) -> dict:
        """Everything: Python int/float scalars and numpy arrays (see `load_state_dict`). The big arrays are the
        buffer's own, not copies, so that a checkpoint holds no second replay in memory: save (or copy) the
        state before the buffer changes.

        Arrays: one per observation key, named by its `state_name`, (M, ...) of its dtype (the camera's
        frames uint8 (M, H, W), scans float32 (M, beams), goals float32 (M, goal_dim)), steps int64
        (M,), actions int64 (M,), rewards float32 (M,), terminated bool (M,), priority_tree float64
        (2P,), rng_state int64 (10,) (the PCG64 state and increment as four 32-bit words each, then
        has_uint32 and uinteger). Every array converts with torch.from_numpy.
        """
        state = {"format": STATE_FORMAT, **self._config()}
        state.update(count=self._count, size=self._size, episode_step=self._episode_step,
                     max_priority=self._max_priority)
        state.update(self._arrays())
        state["priority_tree"] = self._tree.state_dict()["tree"]
        state["rng_state"] = pack_generator(self._rng)
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore a `state_dict()`; arrays may be numpy arrays or CPU tensors, scalars ints/floats/0-d.

        Every array this buffer stores must be there with its shape; arrays it does not store are
        ignored (a camera-only buffer from before per-key storage also held the scans).
        """
        if int(state["format"]) != STATE_FORMAT:
            raise ValueError(f"replay state format {int(state['format'])}, expected {STATE_FORMAT}")
        mine = self._config()
        theirs = {key: int(state[key]) for key in _CONFIG_INTS} | {key: float(state[key]) for key in _CONFIG_FLOATS}
        differ = [f"{key}: {theirs[key]} != {mine[key]}" for key in mine if theirs[key] != mine[key]]
        missing = [name for name in self._arrays() if name not in state]
        if differ or missing:
            raise ValueError("replay state is for another buffer configuration ("
                             + "; ".join(differ + [f"no {name!r}" for name in missing]) + ")")
        counters = {key: _scalar(state[key], np.integer) for key in ("count", "size", "episode_step")}
        count, size, episode_step = counters["count"], counters["size"], counters["episode_step"]
        if count is None or size is None or episode_step is None \
                or not (0 <= size <= min(self.capacity, count) and count < 2**62 and -1 <= episode_step < 2**62):
            raise ValueError(f"replay state counters are not a replay's ({str(counters)[:120]})")
        max_priority = _scalar(state["max_priority"], np.floating)
        if max_priority is None or not 0 < max_priority < np.inf:
            raise ValueError(f"replay state max_priority {str(state['max_priority'])[:40]} is not a positive number")
        tree = np.asarray(state["priority_tree"])
        if not (np.issubdtype(tree.dtype, np.floating) and np.isfinite(tree).all() and (tree >= 0).all()):
            raise ValueError("replay state priority_tree holds negative or non-finite priorities")
        for name, array in self._arrays().items():
            value = np.asarray(state[name])
            if value.shape != array.shape:
                raise ValueError(f"replay state {name!r} has shape {value.shape}, expected {array.shape}")
            array[...] = value
        self._tree.load_state_dict({"capacity": self.slots, "tree": tree})
        self._count, self._size, self._episode_step = int(count), int(size), int(episode_step)
        self._max_priority = float(max_priority)
        self._rng.bit_generator.state = unpack_generator(np.asarray(state["rng_state"]))

    def _config(self) -> dict:
        return {"capacity": self.capacity, "frame_stack": self.frame_stack, "prioritized": int(self.prioritized),
                "alpha": self.alpha, "priority_eps": self.priority_eps}


def _slots(capacity: int, observations: Mapping[str, ObservationSpec], frame_stack: int) -> int:
    """M: the ring of `capacity` transitions and its guard band (a stack's older frames, or the next observation)."""
    stacked = any(spec.stacked for spec in observations.values())
    return capacity + (frame_stack if stacked else 1)


def storage_bytes(capacity: int, observations: Mapping[str, ObservationSpec], frame_stack: int) -> int:
    """What a `ReplayBuffer(capacity, observations, frame_stack)` holds once filled (its `nbytes`), computed
    without allocating it: each slot's observations, step, action, reward and flag, and the sum tree."""
    slots = _slots(capacity, observations, frame_stack)
    per_slot = sum(int(np.prod(spec.shape)) * np.dtype(spec.dtype).itemsize for spec in observations.values())
    per_slot += 8 + 8 + 4 + 1  # steps int64, actions int64, rewards float32, terminated bool
    return slots * per_slot + SumTree.bytes_for(slots)


def _scalar(value: Any, kind: type) -> Any:
    """A checkpoint's scalar (a Python number, a numpy scalar or a 0-d array or tensor) of `kind` (np.integer, or
    np.floating, which takes integers too) as a Python number; None for anything else (a bool, a string, an array)."""
    if isinstance(value, (bool, str, bytes)):
        return None
    try:
        array = np.asarray(value)
    except (TypeError, ValueError, RuntimeError):
        return None
    accepted = np.issubdtype(array.dtype, kind) or kind is np.floating and np.issubdtype(array.dtype, np.integer)
    if array.ndim != 0 or array.dtype == np.bool_ or not accepted:
        return None
    return array.item()


def _value(observation: Mapping[str, np.ndarray], key: str) -> np.ndarray:
    if key not in observation:
        raise ValueError(f"the observation has no {key!r} (it has {', '.join(map(repr, observation))})")
    return observation[key]

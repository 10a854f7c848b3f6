"""Replay memory: each observation stored once, frame stacks rebuilt by index, optional proportional PER.

## Layout
One ring of M slots holds per-step observations (frame uint8 (H, W), scan, goal) and each slot's
step in its episode (0 = the observation after reset). The transition t = (o_t, a_t, r_t, o_{t+1},
terminated_t) lives in the slot of its *next* observation o_{t+1}: that slot also holds a_t, r_t and
terminated_t, and o_t is the slot before it. A slot with step 0 starts an episode and is no
transition. A transition's index (what `sample` returns and `update_priorities` takes) is its slot.

The stack of the observation in slot k with step s is slots k − min(j, s) for j = S−1 … 0 (oldest
first): positions before the episode's first observation repeat that observation, exactly as
`NavEnv` stacks after reset, so a stack never reaches into another episode.

## Overwriting
M = capacity + S (capacity + 1 without frames). Only transitions whose next observation is among the
newest `capacity` observations are sampleable; the S older slots are a guard band holding the frames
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

from dataclasses import dataclass

import numpy as np

from qrkit.agents.sumtree import SumTree
from qrkit.seeding import pack_generator, unpack_generator

STATE_FORMAT = 1
_CONFIG_INTS = ("capacity", "frame_height", "frame_width", "frame_stack", "scan_beams", "goal_dim",
                "use_frames", "prioritized")
_CONFIG_FLOATS = ("alpha", "priority_eps")


@dataclass
class Batch:
    """A sampled batch; all arrays are fresh copies (not views of the buffer)."""

    indices: np.ndarray  # (B,) int64, transition slots for update_priorities
    next_serial: np.ndarray  # (B,) int64, the write number of o_{t+1}: unique over the buffer's life, it names s′
    image: np.ndarray | None  # (B, S, H, W) uint8, oldest frame first; None without frames
    scan: np.ndarray  # (B, beams) float32
    goal: np.ndarray  # (B, goal_dim) float32
    action: np.ndarray  # (B,) int64
    reward: np.ndarray  # (B,) float32
    next_image: np.ndarray | None  # (B, S, H, W) uint8 or None
    next_scan: np.ndarray  # (B, beams) float32
    next_goal: np.ndarray  # (B, goal_dim) float32
    terminated: np.ndarray  # (B,) float32: 1.0 where o_{t+1} is terminal (no bootstrap)
    weights: np.ndarray  # (B,) float32 importance weights, max 1 (all 1 when uniform)

    def __len__(self) -> int:
        return len(self.indices)

    def observations(self) -> tuple[dict[str, np.ndarray | None], dict[str, np.ndarray | None]]:
        """s and s′ by observation key, as NavEnv names them (the images None without frames)."""
        return ({"image": self.image, "scan": self.scan, "goal": self.goal},
                {"image": self.next_image, "scan": self.next_scan, "goal": self.next_goal})


class ReplayBuffer:
    """Ring of observations + transitions with proportional prioritized (or uniform) sampling."""

    def __init__(
        self,
        capacity: int,
        frame_shape: tuple[int, int] = (80, 80),
        frame_stack: int = 4,
        scan_beams: int = 180,
        goal_dim: int = 2,
        use_frames: bool = True,
        prioritized: bool = True,
        alpha: float = 0.6,
        priority_eps: float = 1e-6,
        seed: int = 0,
    ):
        self.capacity = int(capacity)
        self.frame_shape = (int(frame_shape[0]), int(frame_shape[1]))
        self.frame_stack = int(frame_stack)
        self.scan_beams = int(scan_beams)
        self.goal_dim = int(goal_dim)
        self.use_frames = bool(use_frames)
        self.prioritized = bool(prioritized)
        self.alpha = float(alpha)
        self.priority_eps = float(priority_eps)
        if self.capacity < 1 or self.frame_stack < 1 or min(self.frame_shape) < 1:
            raise ValueError("capacity, frame_stack and frame_shape must be >= 1")
        if not self.alpha >= 0 or not self.priority_eps > 0:
            raise ValueError(f"need alpha >= 0 and priority_eps > 0, got {self.alpha}, {self.priority_eps}")
        self.slots = self.capacity + (self.frame_stack if self.use_frames else 1)  # M: ring + guard band
        m = self.slots
        self._frames: np.ndarray | None = np.zeros((m, *self.frame_shape), np.uint8) if self.use_frames else None
        self._scans = np.zeros((m, self.scan_beams), np.float32)
        self._goals = np.zeros((m, self.goal_dim), np.float32)
        self._steps = np.zeros(m, np.int64)  # step of the slot's observation in its episode
        self._actions = np.zeros(m, np.int64)  # a_t of the transition ending here (-1 at episode starts)
        self._rewards = np.zeros(m, np.float32)
        self._terminated = np.zeros(m, np.bool_)
        self._tree = SumTree(m)
        self._back = np.arange(self.frame_stack - 1, -1, -1)  # how far back each stack position looks
        self._count = 0  # observations written so far; the next goes to slot count % M
        self._size = 0  # sampleable transitions
        self._episode_step = -1  # step of the open episode's latest observation; -1: none open
        self._max_priority = 1.0  # largest p^α so far
        self._rng = np.random.Generator(np.random.PCG64(seed))

    # -- adding ------------------------------------------------------------------------------------

    def __len__(self) -> int:
        return self._size

    def start_episode(self, frame: np.ndarray | None, scan: np.ndarray, goal: np.ndarray) -> None:
        """Record the observation after reset (an open episode just ends: truncation)."""
        self._write(frame, scan, goal, step=0, action=-1, reward=0.0, terminated=False)
        self._episode_step = 0

    def add(self, action: int, reward: float, frame: np.ndarray | None, scan: np.ndarray, goal: np.ndarray,
            terminated: bool) -> int:
        """Record a_t, r_t, terminated_t and o_{t+1} (frame ignored without frames) → the transition's index."""
        if self._episode_step < 0:
            raise RuntimeError("no open episode: call start_episode() after reset and after a terminal step")
        step = self._episode_step + 1
        slot = self._write(frame, scan, goal, step=step, action=action, reward=reward, terminated=terminated)
        self._episode_step = -1 if terminated else step
        return slot

    def add_episode(self, frames: np.ndarray | None, scans: np.ndarray, goals: np.ndarray, actions: np.ndarray,
                    rewards: np.ndarray, terminated: np.ndarray) -> None:
        """A whole episode at once: o_0..o_T and T steps; the same state as start_episode + T × add."""
        actions = np.asarray(actions)
        rewards = np.asarray(rewards)
        terminated = np.asarray(terminated, dtype=np.bool_)
        steps = actions.shape[0] if actions.ndim == 1 else -1
        scans, goals = np.asarray(scans), np.asarray(goals)
        if (steps < 0 or rewards.shape != (steps,) or terminated.shape != (steps,)
                or scans.shape != (steps + 1, self.scan_beams) or goals.shape != (steps + 1, self.goal_dim)):
            raise ValueError("add_episode needs actions, rewards, terminated (T,) and scans, goals (T+1, ...)")
        if self.use_frames:
            frames = np.asarray(frames)
            if frames.dtype != np.uint8 or frames.shape != (steps + 1, *self.frame_shape):
                raise ValueError(f"frames must be uint8 {(steps + 1, *self.frame_shape)}, got "
                                 f"{frames.dtype} {frames.shape}")
        if terminated[:-1].any():
            raise ValueError("only an episode's last step can be terminal")
        m, n0 = self.slots, self._count
        n1 = n0 + steps + 1
        first = max(0, steps + 1 - m)  # observations before this one would be overwritten by this call
        slots = (n0 + np.arange(first, steps + 1)) % m
        if self._frames is not None:
            assert frames is not None  # checked above
            self._frames[slots] = frames[first:]
        self._scans[slots] = scans[first:]
        self._goals[slots] = goals[first:]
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

    def _write(self, frame, scan, goal, *, step: int, action: int, reward: float, terminated: bool) -> int:
        scan, goal = np.asarray(scan), np.asarray(goal)
        if scan.shape != (self.scan_beams,) or goal.shape != (self.goal_dim,):
            raise ValueError(f"scan must be ({self.scan_beams},) and goal ({self.goal_dim},), "
                             f"got {scan.shape} and {goal.shape}")
        n = self._count
        slot = n % self.slots
        if self._frames is not None:
            frame = np.asarray(frame)
            if frame.dtype != np.uint8 or frame.shape != self.frame_shape:
                raise ValueError(f"frame must be uint8 {self.frame_shape}, got {frame.dtype} {frame.shape}")
            self._frames[slot] = frame
        self._scans[slot] = scan
        self._goals[slot] = goal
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

    def _gather(self, indices: np.ndarray, weights: np.ndarray) -> Batch:
        steps = self._steps[indices]  # step of o_{t+1}, >= 1
        previous = (indices - 1) % self.slots  # slot of o_t, same episode
        image = next_image = None
        if self._frames is not None:
            image = self._frames[self._stack_slots(previous, steps - 1)]  # (B, S, H, W)
            next_image = self._frames[self._stack_slots(indices, steps)]
        return Batch(
            indices=indices,
            next_serial=self._serials(indices),
            image=image,
            scan=self._scans[previous],
            goal=self._goals[previous],
            action=self._actions[indices],
            reward=self._rewards[indices],
            next_image=next_image,
            next_scan=self._scans[indices],
            next_goal=self._goals[indices],
            terminated=self._terminated[indices].astype(np.float32),
            weights=weights,
        )

    def _stack_slots(self, slots: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """(B,) observation slots and their episode steps → (B, S) frame slots, oldest first."""
        return (slots[:, None] - np.minimum(self._back[None, :], steps[:, None])) % self.slots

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
        arrays: dict[str, np.ndarray] = {"frames": self._frames} if self._frames is not None else {}
        arrays.update(scans=self._scans, goals=self._goals, steps=self._steps, actions=self._actions,
                      rewards=self._rewards, terminated=self._terminated)
        return arrays

    def state_dict(self) -> dict:
        """Everything, as copies: Python int/float scalars and numpy arrays (see `load_state_dict`).

        Arrays: frames uint8 (M, H, W) (only with frames), scans float32 (M, beams), goals float32
        (M, goal_dim), steps int64 (M,), actions int64 (M,), rewards float32 (M,), terminated bool (M,),
        priority_tree float64 (2P,), rng_state int64 (10,) (the PCG64 state and increment as four
        32-bit words each, then has_uint32 and uinteger). Every array converts with torch.from_numpy.
        """
        state = {"format": STATE_FORMAT, **self._config()}
        state.update(count=self._count, size=self._size, episode_step=self._episode_step,
                     max_priority=self._max_priority)
        state.update({name: array.copy() for name, array in self._arrays().items()})
        state["priority_tree"] = self._tree.state_dict()["tree"]
        state["rng_state"] = pack_generator(self._rng)
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore a `state_dict()`; arrays may be numpy arrays or CPU tensors, scalars ints/floats/0-d."""
        if int(state["format"]) != STATE_FORMAT:
            raise ValueError(f"replay state format {int(state['format'])}, expected {STATE_FORMAT}")
        mine = self._config()
        theirs = {key: int(state[key]) for key in _CONFIG_INTS} | {key: float(state[key]) for key in _CONFIG_FLOATS}
        differ = [f"{key}: {theirs[key]} != {mine[key]}" for key in mine if theirs[key] != mine[key]]
        if differ:
            raise ValueError("replay state is for another buffer configuration (" + "; ".join(differ) + ")")
        for name, array in self._arrays().items():
            value = np.asarray(state[name])
            if value.shape != array.shape:
                raise ValueError(f"replay state {name!r} has shape {value.shape}, expected {array.shape}")
            array[...] = value
        self._tree.load_state_dict({"capacity": self.slots, "tree": np.asarray(state["priority_tree"])})
        self._count = int(state["count"])
        self._size = int(state["size"])
        self._episode_step = int(state["episode_step"])
        self._max_priority = float(state["max_priority"])
        self._rng.bit_generator.state = unpack_generator(np.asarray(state["rng_state"]))

    def _config(self) -> dict:
        return {"capacity": self.capacity, "frame_height": self.frame_shape[0], "frame_width": self.frame_shape[1],
                "frame_stack": self.frame_stack, "scan_beams": self.scan_beams, "goal_dim": self.goal_dim,
                "use_frames": int(self.use_frames), "prioritized": int(self.prioritized),
                "alpha": self.alpha, "priority_eps": self.priority_eps}


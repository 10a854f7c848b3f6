"""Replay memory: env-style stacks rebuilt from single frames, PER sampling and weights, checkpoints."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import pytest

from qrkit.agents.replay import Batch, ObservationSpec, ReplayBuffer, storage_bytes

FRAME = (3, 4)  # tiny frames: 12 bytes, the first 4 hold the observation id
STACK = 4
BEAMS = 3


# -- a naive reference: every observation numbered, stacked the way NavEnv stacks ---------------------


@dataclass
class Episode:
    frames: np.ndarray  # (T+1, H, W) uint8
    scans: np.ndarray  # (T+1, BEAMS) float32
    goals: np.ndarray  # (T+1, 2) float32
    actions: np.ndarray  # (T,) int64
    rewards: np.ndarray  # (T,) float32
    terminated: np.ndarray  # (T,) bool


def frame_of(obs_id: int) -> np.ndarray:
    frame = np.full(FRAME, obs_id * 7 % 256, np.uint8)
    frame.reshape(-1)[:4] = np.frombuffer(np.uint32(obs_id).astype("<u4").tobytes(), np.uint8)
    return frame


def ids_of(frames: np.ndarray) -> np.ndarray:
    """(..., H, W) frames → (...) observation ids."""
    flat = np.ascontiguousarray(frames.reshape(*frames.shape[:-2], -1)[..., :4])
    return flat.view("<u4")[..., 0].astype(np.int64)


def make_episodes(lengths, terminal, first_id: int = 0, seed: int = 0) -> list[Episode]:
    """Episodes of the given lengths whose observations are numbered first_id, first_id + 1, …"""
    rng = np.random.default_rng(seed)
    episodes, next_id = [], first_id
    for length, ends_terminal in zip(lengths, terminal):
        ids = np.arange(next_id, next_id + length + 1)
        next_id += length + 1
        episodes.append(Episode(
            frames=np.stack([frame_of(int(i)) for i in ids]) if len(ids) else np.zeros((0, *FRAME), np.uint8),
            scans=np.repeat(ids[:, None], BEAMS, axis=1).astype(np.float32),
            goals=np.stack([ids, -ids], axis=1).astype(np.float32),
            actions=rng.integers(0, 11, length),
            rewards=rng.normal(size=length).astype(np.float32),
            terminated=np.arange(length) == length - 1 if ends_terminal else np.zeros(length, bool),
        ))
    return episodes


def env_stacks(frames: np.ndarray, frame_stack: int) -> np.ndarray:
    """NavEnv._observation, step by step: the first frame repeated, then shift in each new frame."""
    stacks, current = [], None
    for frame in frames:
        current = np.repeat(frame[None], frame_stack, axis=0) if current is None else np.concatenate(
            [current[1:], frame[None]])
        stacks.append(current)
    return np.stack(stacks)


@dataclass
class Reference:
    """Everything about observation id i at row i; transitions keyed by the id of their next observation."""

    stack: np.ndarray
    scan: np.ndarray
    goal: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    action: np.ndarray  # a_t of the transition into observation i
    reward: np.ndarray
    terminated: np.ndarray

    def sampleable(self, written: int, capacity: int) -> set[int]:
        """Next-observation ids of transitions inside the window of the newest `capacity` observations."""
        ids = np.arange(max(written - capacity, 0), written)
        return set(ids[self.step[ids] > 0].tolist())


def reference(episodes: list[Episode]) -> Reference:
    cat = np.concatenate
    return Reference(
        stack=cat([env_stacks(e.frames, STACK) for e in episodes]),
        scan=cat([e.scans for e in episodes]),
        goal=cat([e.goals for e in episodes]),
        episode=cat([np.full(len(e.scans), k) for k, e in enumerate(episodes)]),
        step=cat([np.arange(len(e.scans)) for e in episodes]),
        action=cat([cat([[-1], e.actions]) for e in episodes]),
        reward=cat([cat([[0.0], e.rewards]).astype(np.float32) for e in episodes]),
        terminated=cat([cat([[False], e.terminated]) for e in episodes]),
    )


def obs(frame: np.ndarray | None, scan, goal) -> dict[str, np.ndarray]:
    """An env-style observation: the image a stack whose newest frame is `frame` (none without one)."""
    observation = {"scan": np.asarray(scan), "goal": np.asarray(goal)}
    if frame is not None:
        observation["image"] = np.stack([np.zeros_like(frame), frame])  # the buffer keeps only the newest
    return observation


def add_step_by_step(buffer: ReplayBuffer, episode: Episode) -> list[int]:
    buffer.start_episode(obs(episode.frames[0], episode.scans[0], episode.goals[0]))
    return [buffer.add(episode.actions[t], episode.rewards[t],
                       obs(episode.frames[t + 1], episode.scans[t + 1], episode.goals[t + 1]), episode.terminated[t])
            for t in range(len(episode.actions))]


def add_whole(buffer: ReplayBuffer, episode: Episode) -> None:
    arrays = {"image": episode.frames, "scan": episode.scans, "goal": episode.goals}
    buffer.add_episode({key: arrays[key] for key in buffer.observations}, episode.actions, episode.rewards,
                       episode.terminated)


def check_batch(batch: Batch, ref: Reference, use_frames: bool = True) -> np.ndarray:
    """Compare every field with the reference; → the next-observation ids of the batch."""
    now, after = batch.observation, batch.next_observation
    ids = after["scan"][:, 0].astype(np.int64)
    assert np.all(ref.step[ids] >= 1)  # a transition, not an episode start
    np.testing.assert_array_equal(now["scan"], ref.scan[ids - 1])
    np.testing.assert_array_equal(now["goal"], ref.goal[ids - 1])
    np.testing.assert_array_equal(after["scan"], ref.scan[ids])
    np.testing.assert_array_equal(after["goal"], ref.goal[ids])
    np.testing.assert_array_equal(batch.action, ref.action[ids])
    np.testing.assert_array_equal(batch.reward, ref.reward[ids])
    np.testing.assert_array_equal(batch.terminated, ref.terminated[ids].astype(np.float32))
    np.testing.assert_array_equal(batch.next_serial, ids)  # the buffer's write number of o_{t+1}: its id here
    if use_frames:
        np.testing.assert_array_equal(now["image"], ref.stack[ids - 1])
        np.testing.assert_array_equal(after["image"], ref.stack[ids])
        for stacks in (now["image"], after["image"]):  # no stack reaches into another episode
            np.testing.assert_array_equal(ref.episode[ids_of(stacks)], np.repeat(ref.episode[ids][:, None], STACK, 1))
    else:
        assert list(now) == list(after) == ["scan", "goal"]
    assert batch.indices.dtype == batch.next_serial.dtype == batch.action.dtype == np.int64
    assert batch.reward.dtype == batch.terminated.dtype == batch.weights.dtype == np.float32
    return ids


def specs(frame: tuple[int, int] | None = FRAME, beams: int = BEAMS) -> dict[str, ObservationSpec]:
    """The camera's frames (stacked; none when `frame` is None), the scan and the goal, as the agent stores them."""
    image = {} if frame is None else {"image": ObservationSpec(frame, np.uint8, stacked=True, state_name="frames")}
    return {**image, "scan": ObservationSpec((beams,), np.float32, state_name="scans"),
            "goal": ObservationSpec((2,), np.float32, state_name="goals")}


def tiny_buffer(capacity: int, use_frames: bool = True, **kwargs) -> ReplayBuffer:
    return ReplayBuffer(capacity, specs(FRAME if use_frames else None), frame_stack=STACK, **kwargs)


LENGTHS = [1, 2, 3, 5, 8, 13, 4, 2, 7, 21, 1, 6, 0, 3, 9, 2]
TERMINAL = [True, False, True, True, False, True, False, True, True, False, True, False, False, True, True, False]


# -- frames stored once, stacks rebuilt ----------------------------------------------------------------


@pytest.mark.parametrize("use_frames", [True, False])
def test_samples_equal_env_style_transitions_through_wrap_around(use_frames):
    capacity = 17  # much less than the 106 transitions: the ring wraps several times, mid-episode too
    episodes = make_episodes(LENGTHS, TERMINAL)
    ref = reference(episodes)
    buffer = tiny_buffer(capacity, use_frames=use_frames, prioritized=False, seed=3)
    written = 0
    for episode in episodes:
        add_step_by_step(buffer, episode)
        written += len(episode.scans)
        expected = ref.sampleable(written, capacity)
        assert len(buffer) == len(expected) <= capacity
        if not expected:
            continue
        ids = check_batch(buffer.sample(3000, beta=0.4), ref, use_frames)
        assert set(ids.tolist()) == expected  # every sampleable transition comes up, nothing else


def test_first_stack_of_an_episode_repeats_its_first_frame():
    episodes = make_episodes([2, 3], [False, True], first_id=100)
    buffer = tiny_buffer(50, prioritized=False)
    add_step_by_step(buffer, episodes[0])
    first = add_step_by_step(buffer, episodes[1])[0]
    batch = buffer.sample(200, beta=0.0)
    row = int(np.flatnonzero(batch.indices == first)[0])
    np.testing.assert_array_equal(ids_of(batch.observation["image"][row]), [103, 103, 103, 103])
    np.testing.assert_array_equal(ids_of(batch.next_observation["image"][row]), [103, 103, 103, 104])


def test_terminal_transition_keeps_its_next_observation():
    episodes = make_episodes([6, 2], [True, False], first_id=0)
    buffer = tiny_buffer(50, prioritized=False)
    terminal = add_step_by_step(buffer, episodes[0])[-1]
    with pytest.raises(RuntimeError):  # after a terminal step only a new episode may follow
        buffer.add(0, 0.0, obs(frame_of(99), np.zeros(BEAMS), np.zeros(2)), False)
    add_step_by_step(buffer, episodes[1])
    batch = buffer.sample(300, beta=0.0)
    rows = np.flatnonzero(batch.indices == terminal)
    assert rows.size and np.all(batch.terminated[rows] == 1.0)
    assert np.count_nonzero(batch.terminated) == rows.size  # the only terminal transition
    np.testing.assert_array_equal(ids_of(batch.observation["image"][rows[0]]), [2, 3, 4, 5])
    np.testing.assert_array_equal(ids_of(batch.next_observation["image"][rows[0]]), [3, 4, 5, 6])
    np.testing.assert_array_equal(batch.next_observation["scan"][rows[0]], [6.0, 6.0, 6.0])


def test_without_frames_no_frame_is_stored():
    with_frames = tiny_buffer(100)
    without = tiny_buffer(100, use_frames=False)
    assert with_frames.nbytes - without.nbytes >= 100 * 12
    assert "frames" not in without.state_dict()
    without.start_episode(obs(None, np.ones(BEAMS), np.zeros(2)))
    without.add(3, 1.5, obs(frame_of(1), np.full(BEAMS, 2.0), np.ones(2)), True)  # a frame it does not store
    batch = without.sample(4, beta=0.4)
    assert "image" not in batch.observation and "image" not in batch.next_observation
    np.testing.assert_array_equal(batch.observation["scan"], np.ones((4, BEAMS), np.float32))
    np.testing.assert_array_equal(batch.next_observation["scan"], np.full((4, BEAMS), 2.0, np.float32))
    np.testing.assert_array_equal(batch.action, [3, 3, 3, 3])


def test_rejects_malformed_observations():
    buffer = tiny_buffer(10)
    with pytest.raises(ValueError):
        buffer.start_episode(obs(frame_of(0).astype(np.float32), np.zeros(BEAMS), np.zeros(2)))
    with pytest.raises(ValueError):
        buffer.start_episode(obs(frame_of(0), np.zeros(BEAMS + 1), np.zeros(2)))
    with pytest.raises(ValueError):  # a bare frame is not the env's stack
        buffer.start_episode({**obs(None, np.zeros(BEAMS), np.zeros(2)), "image": frame_of(0)})
    with pytest.raises(ValueError, match="'image'"):
        buffer.start_episode(obs(None, np.zeros(BEAMS), np.zeros(2)))
    with pytest.raises(RuntimeError):
        buffer.add(0, 0.0, obs(frame_of(1), np.zeros(BEAMS), np.zeros(2)), False)
    with pytest.raises(ValueError):
        buffer.sample(4, beta=0.4)  # empty
    episode = make_episodes([3], [True])[0]
    episode.terminated[0] = True
    with pytest.raises(ValueError):
        add_whole(buffer, episode)


# -- prioritized sampling ------------------------------------------------------------------------------


def lidar_buffer(transitions: int, **kwargs) -> tuple[ReplayBuffer, np.ndarray]:
    """A frameless buffer holding one episode of `transitions` steps → (buffer, their indices)."""
    buffer = tiny_buffer(transitions, use_frames=False, **kwargs)
    episode = make_episodes([transitions], [False])[0]
    return buffer, np.array(add_step_by_step(buffer, episode))


def test_sampling_frequencies_follow_priorities():
    buffer, indices = lidar_buffer(8, alpha=0.6, seed=4)
    raw = np.array([0.1, 2.0, 0.5, 0.0, 5.0, 1.0, 3.0, 0.25])
    buffer.update_priorities(indices, raw)
    expected = (raw + 1e-6) ** 0.6 / ((raw + 1e-6) ** 0.6).sum()
    counts = np.zeros(8)
    slot_to_rank = {int(slot): rank for rank, slot in enumerate(indices)}
    for _ in range(4000):  # 200k draws
        drawn = buffer.sample(50, beta=0.4).indices
        np.add.at(counts, [slot_to_rank[int(s)] for s in drawn], 1)
    chi_square = ((counts - 200_000 * expected) ** 2 / (200_000 * expected)).sum()
    assert chi_square < 29.9  # the 99.99th percentile for 7 degrees of freedom
    assert counts[3] > 0  # |δ| = 0 still leaves eps^α > 0


def test_importance_weights_by_hand():
    buffer, indices = lidar_buffer(4, alpha=1.0, priority_eps=1e-6)
    buffer.update_priorities(indices, np.array([1.0, 1.0, 2.0, 4.0]) - 1e-6)  # p ≈ 1, 1, 2, 4
    # P = 1/8, 1/8, 1/4, 1/2 and N = 4: N·P = 0.5, 0.5, 1, 2. Stratified with B = 4, the segments
    # [0,2), [2,4), [4,6), [6,8) fall on leaf 0 or 1, leaf 2, leaf 3, leaf 3.
    for beta, expected in ((1.0, [1.0, 0.5, 0.25, 0.25]), (0.5, [1.0, 2 ** -0.5, 0.5, 0.5])):
        batch = buffer.sample(4, beta=beta)
        assert batch.indices[0] in indices[:2]
        np.testing.assert_array_equal(batch.indices[1:], indices[[2, 3, 3]])
        np.testing.assert_allclose(batch.weights, expected, rtol=1e-6)
    np.testing.assert_array_equal(buffer.sample(4, beta=0.0).weights, np.ones(4, np.float32))


def test_stratified_sampling_with_equal_priorities_draws_each_once():
    buffer, indices = lidar_buffer(16)
    for _ in range(5):
        batch = buffer.sample(16, beta=0.4)
        np.testing.assert_array_equal(np.sort(batch.indices), np.sort(indices))
        np.testing.assert_array_equal(batch.weights, np.ones(16, np.float32))


def test_new_transitions_get_the_running_max_priority():
    buffer = tiny_buffer(4, use_frames=False, alpha=0.5)
    buffer.start_episode(obs(None, np.zeros(BEAMS), np.zeros(2)))
    first = buffer.add(0, 0.0, obs(None, np.zeros(BEAMS), np.zeros(2)), False)
    assert buffer.priorities(np.array([first]))[0] == 1.0 == buffer.max_priority
    buffer.update_priorities(np.array([first]), np.array([-8.0]))  # |δ| counts
    top = (8.0 + 1e-6) ** 0.5
    assert buffer.max_priority == top
    second = buffer.add(0, 0.0, obs(None, np.zeros(BEAMS), np.zeros(2)), False)
    assert buffer.priorities(np.array([second]))[0] == top
    buffer.update_priorities(np.array([first, second]), np.array([0.5, 0.25]))  # the max never falls
    third = buffer.add(0, 0.0, obs(None, np.zeros(BEAMS), np.zeros(2)), False)
    assert buffer.priorities(np.array([third]))[0] == top == buffer.max_priority


def test_transitions_leaving_the_window_get_zero_priority_and_stay_there():
    buffer = tiny_buffer(3)  # 3 + 4 slots: the two oldest transitions sit in the guard band
    buffer.start_episode(obs(frame_of(0), np.zeros(BEAMS), np.zeros(2)))
    slots = [buffer.add(0, 0.0, obs(frame_of(i), np.full(BEAMS, i), np.zeros(2)), False) for i in range(1, 6)]
    assert len(set(slots)) == 5
    np.testing.assert_array_equal(buffer.priorities(np.array(slots)), [0.0, 0.0, 1.0, 1.0, 1.0])
    buffer.update_priorities(np.array(slots[:2]), np.array([5.0, 5.0]))  # stale indices: skipped
    np.testing.assert_array_equal(buffer.priorities(np.array(slots)), [0.0, 0.0, 1.0, 1.0, 1.0])
    assert buffer.max_priority == 1.0 and len(buffer) == 3
    assert set(buffer.sample(100, beta=0.4).next_observation["scan"][:, 0].tolist()) == {3.0, 4.0, 5.0}


def test_uniform_sampling():
    buffer, indices = lidar_buffer(10, prioritized=False, seed=5)
    buffer.update_priorities(indices, np.arange(10.0))  # ignored
    batch = buffer.sample(100_000, beta=1.0)
    np.testing.assert_array_equal(batch.weights, np.ones(100_000, np.float32))
    counts = np.array([np.count_nonzero(batch.indices == slot) for slot in indices])
    assert counts.sum() == 100_000
    assert ((counts - 10_000) ** 2 / 10_000).sum() < 33.7  # 99.99th percentile, 9 degrees of freedom


def test_sampling_is_reproducible_from_the_seed():
    def draws(seed: int) -> list[np.ndarray]:
        buffer, _ = lidar_buffer(30, seed=seed)
        return [buffer.sample(8, beta=0.4).indices for _ in range(3)]

    assert all(np.array_equal(a, b) for a, b in zip(draws(7), draws(7)))
    assert not all(np.array_equal(a, b) for a, b in zip(draws(7), draws(8)))
    buffer, _ = lidar_buffer(30, seed=7)  # an explicit rng leaves the buffer's own stream alone
    buffer.sample(8, beta=0.4, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(buffer.sample(8, beta=0.4).indices, draws(7)[0])


# -- bulk prefill and checkpoints ----------------------------------------------------------------------


def assert_same_state(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            assert a[key].dtype == b[key].dtype, key
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        else:
            assert type(a[key]) is type(b[key]) and a[key] == b[key], key


@pytest.mark.parametrize("use_frames", [True, False])
def test_add_episode_equals_step_by_step(use_frames):
    lengths = [*LENGTHS, 40, 1, 0, 25]  # 40 > the ring: one call overwrites its own start
    episodes = make_episodes(lengths, [*TERMINAL, False, True, True, False])
    bulk = tiny_buffer(17, use_frames=use_frames)
    steps = tiny_buffer(17, use_frames=use_frames)
    rng = np.random.default_rng(6)
    for k, episode in enumerate(episodes):
        add_whole(bulk, episode)
        add_step_by_step(steps, episode)
        assert_same_state(bulk.state_dict(), steps.state_dict())
        if len(bulk) and k % 3 == 0:  # priorities away from 1, so new transitions get a new max
            indices = bulk.sample(5, beta=0.4, rng=np.random.default_rng(k)).indices
            td = rng.normal(size=5) * 3
            bulk.update_priorities(indices, td)
            steps.update_priorities(indices, td)
    episode = make_episodes([3], [True], first_id=10_000)[0]  # a bulk episode may continue step by step
    episode.terminated[-1] = False
    add_whole(bulk, episode)
    add_step_by_step(steps, episode)
    bulk.add(1, 1.0, obs(frame_of(9), np.zeros(BEAMS), np.zeros(2)), True)
    steps.add(1, 1.0, obs(frame_of(9), np.zeros(BEAMS), np.zeros(2)), True)
    assert_same_state(bulk.state_dict(), steps.state_dict())


def filled_buffer(seed: int = 9) -> ReplayBuffer:
    buffer = tiny_buffer(17, seed=seed)
    for episode in make_episodes(LENGTHS[:9], TERMINAL[:9]):
        add_step_by_step(buffer, episode)
    for _ in range(3):
        batch = buffer.sample(6, beta=0.5)
        buffer.update_priorities(batch.indices, batch.reward * 2)
    return buffer


def continue_training(buffer: ReplayBuffer) -> list[Batch]:
    batches = []
    episodes = make_episodes([5, 7], [True, False], first_id=5000, seed=1)
    for episode in episodes:
        add_step_by_step(buffer, episode)
        for _ in range(3):
            batch = buffer.sample(6, beta=0.7)
            buffer.update_priorities(batch.indices, batch.reward - 1)
            batches.append(batch)
    return batches


def assert_same_batches(a: list[Batch], b: list[Batch]) -> None:
    for x, y in zip(a, b, strict=True):
        for field in Batch.__dataclass_fields__:
            a, b = getattr(x, field), getattr(y, field)
            if isinstance(a, dict):
                assert a.keys() == b.keys(), field
                for key in a:
                    np.testing.assert_array_equal(a[key], b[key], err_msg=f"{field}[{key!r}]")
            else:
                np.testing.assert_array_equal(a, b, err_msg=field)


def test_state_dict_round_trip_continues_bit_identically():
    original = filled_buffer()
    state = original.state_dict()
    for key, value in state.items():  # plain types only
        assert type(value) in (int, float, np.ndarray), key
    assert state["rng_state"].dtype == np.int64 and state["frames"].dtype == np.uint8
    restored = tiny_buffer(17, seed=123)  # another seed: the generator state comes from the checkpoint
    restored.load_state_dict(state)
    assert_same_batches(continue_training(original), continue_training(restored))
    assert_same_state(original.state_dict(), restored.state_dict())


def test_state_dict_holds_the_buffers_own_arrays_and_survives_torch_weights_only_load():
    torch = pytest.importorskip("torch")
    original = filled_buffer()
    state = original.state_dict()
    assert np.shares_memory(state["frames"], original._observations["image"])  # no second replay in memory
    before = continue_training(filled_buffer())
    stream = io.BytesIO()
    torch.save({k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in state.items()}, stream)
    original.start_episode(obs(frame_of(7), np.zeros(BEAMS), np.zeros(2)))  # mutating after the save
    stream.seek(0)
    loaded = torch.load(stream, weights_only=True)
    restored = tiny_buffer(17)
    restored.load_state_dict(loaded)
    assert_same_batches(before, continue_training(restored))


def test_load_state_dict_rejects_another_configuration():
    state = filled_buffer().state_dict()
    with pytest.raises(ValueError, match="capacity"):
        tiny_buffer(18).load_state_dict(state)
    with pytest.raises(ValueError, match="alpha"):
        tiny_buffer(17, alpha=0.5).load_state_dict(state)
    with pytest.raises(ValueError, match="'scans'"):  # an array the buffer stores is not there
        tiny_buffer(17).load_state_dict({k: v for k, v in state.items() if k != "scans"})
    with pytest.raises(ValueError, match="'frames' has shape"):
        ReplayBuffer(17, specs((4, 3)), frame_stack=STACK).load_state_dict(state)


def legacy_state(buffer: ReplayBuffer, use_frames: bool = True, scans: np.ndarray | None = None) -> dict:
    """`buffer`'s state as the fixed-ring buffer (frames, scans and goals) wrote it, format 1: with its
    frame_height, frame_width, scan_beams, goal_dim and use_frames, and, for a buffer without the scan,
    the scans it stored all the same."""
    state = buffer.state_dict()
    state = {"format": 1, "capacity": state.pop("capacity"), "frame_height": FRAME[0], "frame_width": FRAME[1],
             "frame_stack": state.pop("frame_stack"), "scan_beams": BEAMS, "goal_dim": 2,
             "use_frames": int(use_frames), **{k: v for k, v in state.items() if k != "format"}}
    if scans is not None:
        state["scans"] = scans
    return state


@pytest.mark.parametrize("keys", [("image", "scan", "goal"), ("scan", "goal"), ("image", "goal")])
def test_loads_a_state_from_before_per_key_storage(keys):
    spec = {key: value for key, value in specs().items() if key in keys}
    def buffer(seed: int) -> ReplayBuffer:
        return ReplayBuffer(17, spec, frame_stack=STACK, seed=seed)

    original = buffer(9)
    for episode in make_episodes(LENGTHS[:9], TERMINAL[:9]):
        add_step_by_step(original, episode)
    old_scans = None if "scan" in keys else np.ones((original.slots, BEAMS), np.float32)  # camera-only runs had them
    state = legacy_state(original, use_frames="image" in keys, scans=old_scans)
    restored = buffer(123)
    restored.load_state_dict(state)
    assert_same_state(original.state_dict(), restored.state_dict())
    for _ in range(3):
        a, b = original.sample(6, beta=0.5), restored.sample(6, beta=0.5)
        assert_same_batches([a], [b])
        assert list(a.observation) == list(keys)
        original.update_priorities(a.indices, a.reward)
        restored.update_priorities(b.indices, b.reward)


# -- memory --------------------------------------------------------------------------------------------


def test_paper_configuration_fits_half_a_gigabyte():
    capacity, frame, stack, beams = 40_000, (80, 80), 4, 180  # Table III: experience pool 40000
    buffer = ReplayBuffer(capacity, specs(frame, beams), frame_stack=stack)
    state = buffer.state_dict()
    stored = sum(v.nbytes for k, v in state.items() if isinstance(v, np.ndarray) and k != "rng_state")
    assert buffer.nbytes == stored == storage_bytes(capacity, specs(frame, beams), stack)  # known before allocating
    assert state["frames"].nbytes == (capacity + stack) * 80 * 80  # one frame per observation
    assert buffer.nbytes <= 0.5e9
    observation = stack * 80 * 80 + beams * 4 + 2 * 4  # uint8 stack, float32 scan and goal
    naive = capacity * (2 * observation + 8 + 4 + 1)  # s and s' stacked per transition, a, r, done
    assert naive >= 4 * buffer.nbytes

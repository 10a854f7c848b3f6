"""The sum tree: sums and prefix search on hand values, duplicates, float edges, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

from qrkit.agents.sumtree import SumTree


def hand_tree() -> SumTree:
    tree = SumTree(5)  # 8 leaves, 3 of them padding
    tree.update(np.arange(5), np.array([1.0, 2.0, 3.0, 4.0, 0.0]))
    return tree


def test_sums_on_hand_values():
    tree = hand_tree()
    assert tree.total == 10.0
    expected = np.zeros(16)
    expected[8:13] = [1, 2, 3, 4, 0]
    expected[4:8] = [3, 7, 0, 0]
    expected[2:4] = [10, 0]
    expected[1] = 10
    np.testing.assert_array_equal(tree.state_dict()["tree"], expected)
    np.testing.assert_array_equal(tree.get(np.array([3, 0, 4])), [4.0, 1.0, 0.0])


def test_prefix_search_on_hand_values():
    tree = hand_tree()  # prefix sums: leaf 0 [0,1), 1 [1,3), 2 [3,6), 3 [6,10)
    values = np.array([0.0, 0.999, 1.0, 2.999, 3.0, 5.999, 6.0, 9.999])
    np.testing.assert_array_equal(tree.find(values), [0, 0, 1, 1, 2, 2, 3, 3])
    assert tree.find(np.array([0.5])).dtype == np.int64


def test_search_skips_zero_leaves_and_clamps_out_of_range_values():
    tree = hand_tree()
    tree.update(np.array([1]), np.array([0.0]))  # leaf 1 now has zero width at 1.0
    np.testing.assert_array_equal(tree.find(np.array([0.999, 1.0, 3.999])), [0, 2, 2])
    # at or past the total (float round-off in a caller) → the last positive leaf, never the zero leaf 4
    np.testing.assert_array_equal(tree.find(np.array([8.0, 9.0, 1e9])), [3, 3, 3])
    np.testing.assert_array_equal(tree.find(np.array([-1.0])), [0])


def test_search_never_returns_a_zero_or_padding_leaf_at_float_edges():
    rng = np.random.default_rng(1)
    capacity = 1000  # 1024 leaves: 24 of padding
    priorities = rng.random(capacity) ** 3 * 1e-3
    priorities[rng.random(capacity) < 0.3] = 0.0
    priorities[-1] = 0.0  # the last real leaf is empty too
    tree = SumTree(capacity)
    tree.update(np.arange(capacity), priorities)
    total = tree.total
    edges = np.concatenate([rng.random(100_000) * total, [0.0, total, np.nextafter(total, 0), total * (1 + 1e-15)],
                            np.cumsum(priorities)])  # the boundaries, as a caller would round them
    found = tree.find(edges)
    assert found.min() >= 0 and found.max() < capacity
    assert np.all(priorities[found] > 0)


def test_search_on_a_fine_grid_splits_mass_in_proportion():
    tree = SumTree(6)
    priorities = np.array([0.5, 0.0, 2.0, 1.0, 0.25, 4.25])  # total 8
    tree.update(np.arange(6), priorities)
    grid = (np.arange(8000) + 0.5) / 8000 * tree.total
    counts = np.bincount(tree.find(grid), minlength=6)
    np.testing.assert_array_equal(counts, priorities * 1000)


def test_duplicate_indices_last_write_wins():
    small = SumTree(10)
    small.update(np.array([2, 2, 2]), np.array([5.0, 1.0, 7.0]))
    assert small.get(np.array([2]))[0] == 7.0 and small.total == 7.0
    big = SumTree(10)  # more leaves than the scalar fast path takes
    big.update(np.array([0, 1, 0, 3, 1, 0, 9]), np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]))
    np.testing.assert_array_equal(big.get(np.array([0, 1, 3, 9])), [6.0, 5.0, 4.0, 7.0])
    assert big.total == 22.0


def test_small_and_batched_updates_give_bit_identical_trees():
    rng = np.random.default_rng(2)
    indices = rng.integers(0, 37, 400)
    priorities = rng.random(400) * 10.0 ** rng.integers(-8, 8, 400)  # wide range: sums round
    one_by_one, chunked, batched = SumTree(37), SumTree(37), SumTree(37)
    for i, p in zip(indices, priorities):
        one_by_one.update(np.array([i]), np.array([p]))
    for start in range(0, 400, 3):
        chunked.update(indices[start:start + 3], priorities[start:start + 3])
    batched.update(indices, priorities)
    np.testing.assert_array_equal(one_by_one.state_dict()["tree"], batched.state_dict()["tree"])
    np.testing.assert_array_equal(chunked.state_dict()["tree"], batched.state_dict()["tree"])


def test_capacity_one():
    tree = SumTree(1)
    tree.update(np.array([0]), np.array([2.5]))
    assert tree.total == 2.5
    np.testing.assert_array_equal(tree.find(np.array([0.0, 2.4, 3.0])), [0, 0, 0])


def test_invalid_input():
    tree = SumTree(4)
    with pytest.raises(ValueError):
        tree.find(np.array([0.0]))  # empty tree
    with pytest.raises(IndexError):
        tree.update(np.array([4]), np.array([1.0]))
    with pytest.raises(IndexError):
        tree.get(np.array([-1]))
    with pytest.raises(ValueError):
        tree.update(np.array([0]), np.array([-1.0]))
    with pytest.raises(ValueError):
        tree.update(np.array([0]), np.array([np.nan]))
    with pytest.raises(ValueError):
        tree.update(np.array([0, 1]), np.array([1.0]))
    with pytest.raises(ValueError):
        SumTree(0)


def test_state_dict_round_trip():
    tree = hand_tree()
    state = tree.state_dict()
    assert isinstance(state["capacity"], int) and state["tree"].dtype == np.float64
    tree.update(np.array([0]), np.array([100.0]))  # the state is a copy
    restored = SumTree(5)
    restored.load_state_dict(state)
    np.testing.assert_array_equal(restored.state_dict()["tree"], hand_tree().state_dict()["tree"])
    with pytest.raises(ValueError):
        SumTree(9).load_state_dict(state)

"""The sum tree behind proportional prioritized replay (Schaul et al. 2016, Appendix B.2.1).

One float64 array `tree` of size 2·P, P = capacity rounded up to a power of two: node 1 is the root,
node i has children 2i and 2i+1, and leaf j (the priority of item j) sits at node P + j. Leaves at
j ≥ capacity stay 0. Every internal node equals the float sum of its two children, recomputed from
them on each update (never adjusted by deltas), so the tree is a pure function of its leaves: two
trees with the same leaves are bit-identical whatever order the leaves were written in.

Batch operations are vectorized and loop only over the log2(P) levels; an update of a few leaves
(one replay step) walks them up in plain Python instead, with the same sums.
"""

from __future__ import annotations

import numpy as np

_SMALL = 4  # updates of at most this many leaves walk the tree in Python


class SumTree:
    """Leaf priorities with O(log n) update and prefix-sum search; the tree keeps no max."""

    def __init__(self, capacity: int):
        capacity = int(capacity)
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._leaves = 1 << (capacity - 1).bit_length()  # P, the smallest power of two >= capacity
        self._depth = self._leaves.bit_length() - 1  # levels between the root and the leaves
        self._tree = np.zeros(2 * self._leaves, dtype=np.float64)

    @property
    def total(self) -> float:
        """Sum of all leaves."""
        return float(self._tree[1])

    @property
    def nbytes(self) -> int:
        return self._tree.nbytes

    @staticmethod
    def bytes_for(capacity: int) -> int:
        """The `nbytes` of a tree of `capacity` leaves."""
        return 2 * (1 << (int(capacity) - 1).bit_length()) * np.dtype(np.float64).itemsize

    def get(self, indices: np.ndarray) -> np.ndarray:
        """Leaf values (float64) at `indices`."""
        return self._tree[self._leaves + self._check_indices(indices)]

    def update(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """Set leaves `indices` to `priorities` (finite, >= 0); for a repeated index the last write wins."""
        indices = self._check_indices(indices)
        priorities = np.asarray(priorities, dtype=np.float64).reshape(-1)
        if priorities.shape != indices.shape:
            raise ValueError(f"{indices.size} indices but {priorities.size} priorities")
        if indices.size == 0:
            return
        if not np.all(np.isfinite(priorities)) or np.any(priorities < 0):
            raise ValueError("priorities must be finite and >= 0")
        if indices.size <= _SMALL:  # the per-step path (replay add): plain scalar walks are ~10x faster
            tree = self._tree
            for leaf, priority in dict(zip(indices.tolist(), priorities.tolist())).items():  # last write wins
                node = leaf + self._leaves
                tree[node] = priority
                node >>= 1
                while node:
                    tree[node] = tree[2 * node] + tree[2 * node + 1]
                    node >>= 1
            return
        if indices.size > 1:
            # numpy gives no order guarantee for repeated fancy-index writes: keep each index's last value.
            indices, last = np.unique(indices[::-1], return_index=True)  # sorted, deduplicated
            priorities = priorities[::-1][last]
        nodes = indices + self._leaves
        self._tree[nodes] = priorities
        for _ in range(self._depth):
            nodes = nodes >> 1  # still sorted: neighbours may now share a parent
            if nodes.size > 1:
                nodes = nodes[np.concatenate(([True], nodes[1:] != nodes[:-1]))]
            self._tree[nodes] = self._tree[2 * nodes] + self._tree[2 * nodes + 1]

    def find(self, values: np.ndarray) -> np.ndarray:
        """Leaf index j with prefix(j) <= v < prefix(j) + leaf(j) for each v in [0, total) → int64.

        Never returns a zero leaf (hence never one at or beyond `capacity`): the descent only enters
        subtrees with a positive sum, so a v that rounding pushes to or past a boundary (v >= total,
        or v left over on the right of a subtree) lands on the nearest positive leaf instead.
        """
        values = np.array(values, dtype=np.float64).reshape(-1)  # a copy: it is consumed below
        if not np.all(np.isfinite(values)):
            raise ValueError("values must be finite")
        if not self._tree[1] > 0:
            raise ValueError("find() on a tree whose leaves are all zero")
        nodes = np.ones(values.shape, dtype=np.int64)
        for _ in range(self._depth):
            left = 2 * nodes
            left_sum = self._tree[left]
            right_sum = self._tree[left + 1]
            go_right = ((values >= left_sum) & (right_sum > 0)) | (left_sum <= 0)
            values = np.where(go_right, values - left_sum, values)
            nodes = left + go_right
        return nodes - self._leaves

    def state_dict(self) -> dict:
        """{"capacity": int, "tree": float64 (2P,) copy}."""
        return {"capacity": self.capacity, "tree": self._tree.copy()}

    def load_state_dict(self, state: dict) -> None:
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"state is for capacity {int(state['capacity'])}, this tree has {self.capacity}")
        tree = np.asarray(state["tree"], dtype=np.float64)
        if tree.shape != self._tree.shape:
            raise ValueError(f"tree array has shape {tree.shape}, expected {self._tree.shape}")
        self._tree[:] = tree

    def _check_indices(self, indices: np.ndarray) -> np.ndarray:
        indices = np.asarray(indices)
        if indices.size and not np.issubdtype(indices.dtype, np.integer):
            raise TypeError(f"indices must be integers, got {indices.dtype}")
        indices = indices.astype(np.int64, copy=False).reshape(-1)
        if indices.size and (indices.min() < 0 or indices.max() >= self.capacity):
            raise IndexError(f"index outside [0, {self.capacity})")
        return indices

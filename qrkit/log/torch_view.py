"""A dataset's transitions as a `torch.utils.data.Dataset`, for training code of one's own.

Transition i is found by the rows' step counts alone, so indexing opens no file until an episode is
needed; the last few episodes read are kept (per DataLoader worker), which a shuffled loader
revisits often enough on small datasets and which bounds memory on large ones.
"""

from __future__ import annotations

import bisect
from collections import OrderedDict
from typing import TYPE_CHECKING

import numpy as np
import torch

from qrkit.log.dataset import DatasetError
from qrkit.log.reader import TRANSITION_TOPICS, Transitions
from qrkit.sim.sensors import SENSORS

if TYPE_CHECKING:
    from qrkit.log.dataset import Dataset

KEYS = tuple(sensor.key for sensor in SENSORS.values())
FIELDS = (*KEYS, "action", "reward", *(f"next_{key}" for key in KEYS), "terminated", "truncated")
"""A transition's fields, as `Transitions` names them: each sensor's observation key, then s′'s."""


class TransitionDataset(torch.utils.data.Dataset):
    """Index i → {"image": (S, H, W) uint8, "scan": (beams,) float32, "goal": (2,) float32, "action": int64,
    "reward": float64, "next_image", "next_scan", "next_goal", "terminated": bool, "truncated": bool}, all
    tensors, in episode order (shuffle with a DataLoader)."""

    def __init__(self, dataset: Dataset, frame_stack: int | None = None, cached_episodes: int = 8):
        self._dataset = dataset
        self._stack = dataset.config.camera.frame_stack if frame_stack is None else frame_stack
        self._starts = np.concatenate([[0], np.cumsum([row["steps"] for row in dataset.rows])]).tolist()
        self._cached_episodes = max(cached_episodes, 1)
        self._cache: OrderedDict[int, Transitions] = OrderedDict()

    def __len__(self) -> int:
        return int(self._starts[-1])

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"transition {index} of {len(self)}")
        episode = bisect.bisect_right(self._starts, index) - 1
        step = index - self._starts[episode]
        transitions = self._episode(episode)
        return {name: torch.as_tensor(np.asarray(getattr(transitions, name)[step])) for name in FIELDS}

    def _episode(self, episode: int) -> Transitions:
        if episode in self._cache:
            self._cache.move_to_end(episode)
            return self._cache[episode]
        row = self._dataset.rows[episode]
        transitions = self._dataset.read(row, TRANSITION_TOPICS).transitions(self._stack)
        if len(transitions) != row["steps"]:
            raise DatasetError(f"{self._dataset.root / row['file']}: {len(transitions)} transitions, its row says "
                               f"{row['steps']}")
        self._cache[episode] = transitions
        if len(self._cache) > self._cached_episodes:
            self._cache.popitem(last=False)
        return transitions

"""A qrkit dataset as a Minari dataset (Farama's offline-RL standard, `minari` 0.5).

Each episode becomes a Minari episode with the observations of `qrkit/Nav-v0` (the Dict of the 4-frame
image stack, the scan and the goal state, o_0 … o_T, stacks rebuilt exactly as the env builds them), the
actions, rewards, terminations and truncations. The env spec carries the recorded task config, so
`minari.load_dataset(NAME).recover_environment()` makes that same task. Images are stored as they are
(no JPEG: the round trip is exact). qrkit's provenance goes into the description, which is the one
free-text field Minari keeps.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from qrkit.errors import QrkitError
from qrkit.log.dataset import Dataset
from qrkit.log.reader import TRANSITION_TOPICS, stack_indices
from qrkit.registration import ENV_ID

if TYPE_CHECKING:  # minari loads only when a dataset is exported
    from minari.data_collector.episode_buffer import EpisodeBuffer

    from qrkit.log.reader import EpisodeLog


class ExportError(QrkitError):
    """A dataset cannot be exported: a bad name, an existing target, a missing extra."""


DATASET_ID = re.compile(r"(?:[A-Za-z0-9_][A-Za-z0-9_-]*/)*[A-Za-z0-9_][A-Za-z0-9_-]*-v[0-9]+")
"""A Minari dataset id as qrkit takes it: namespaces, a name and its version; no dots, so no `..`, and no
leading slash: the id names a folder inside MINARI_DATASETS_PATH and must not lead out of it."""


def export_minari(dataset: Dataset, name: str, *, overwrite: bool = False,
                  reference: tuple[float, float] | None = None) -> Any:
    """Write `dataset` as the Minari dataset `name` ("namespace/name-v0" or "name-v0") and return it. `reference`
    (ref_min_score, ref_max_score): the mean returns that `minari.get_normalized_score` maps to 0 and 1 (D4RL's
    random and expert, ×100 in its tables; qrkit's tables take random and the online agent)."""
    if reference is not None and not (all(math.isfinite(x) for x in reference) and reference[0] < reference[1]):
        raise ExportError(f"reference scores {reference[0]!r}, {reference[1]!r}: two finite returns, the minimum "
                          "first and below the maximum")
    if not DATASET_ID.fullmatch(name) or len(name) > 200:
        raise ExportError(f"{name[:80]!r}: not a Minari dataset id such as qrkit/sample-small-v0 (namespaces and a "
                          "name of letters, digits, _ and -, then -v and a version number)")
    try:
        import minari  # noqa: F401 (only to say it is missing)
    except ImportError:
        raise ExportError("Minari is not installed: pip install 'qrkit[minari]'") from None
    with _absolute_datasets_path():
        return _export(dataset, name, overwrite, reference)


@contextlib.contextmanager
def _absolute_datasets_path() -> Iterator[None]:
    """Minari joins a relative MINARI_DATASETS_PATH onto itself (runs/minari/…/data/runs/minari/…): it gets
    the absolute path for the export."""
    root = os.environ.get("MINARI_DATASETS_PATH")
    if root is None or os.path.isabs(root):
        yield
        return
    os.environ["MINARI_DATASETS_PATH"] = os.path.abspath(root)
    try:
        yield
    finally:
        os.environ["MINARI_DATASETS_PATH"] = root


def _export(dataset: Dataset, name: str, overwrite: bool, reference: tuple[float, float] | None) -> Any:
    import minari

    existing = name in minari.list_local_datasets()
    if existing and not overwrite:
        raise ExportError(f"Minari dataset {name!r} exists; choose another --out or pass --overwrite")
    if not dataset.rows:
        raise ExportError(f"{dataset.root}: no episodes to export")
    config = dataset.config
    spec = gym.spec(ENV_ID)
    spec = gym.envs.registration.EnvSpec(id=spec.id, entry_point=spec.entry_point,
                                         max_episode_steps=config.episode.max_steps,
                                         kwargs={"config": config.to_dict()})
    env = gym.make(spec)  # the observation and action spaces, from the env itself
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    buffers = [_episode(log, config.camera.frame_stack) for log in dataset.episodes(TRANSITION_TOPICS)]
    provenance = {"qrkit_dataset": str(Path(dataset.root).resolve().name), "recording": dataset.info.get("recording"),
                  "qrkit_version": dataset.info.get("qrkit_version"), "provenance": dataset.info.get("provenance")}
    # Every episode is read above, before anything is touched: a damaged one fails there. The dataset being
    # replaced is moved aside, not deleted, until its replacement is complete.
    from minari.storage.datasets_root_dir import get_dataset_path

    target = get_dataset_path(name)
    aside = target.with_name(f".{target.name}.qrkit-replaced")
    if existing:
        os.replace(target, aside)
    try:
        with warnings.catch_warnings():  # it asks for an author e-mail: a stranger's dataset has none to give
            warnings.simplefilter("ignore", UserWarning)
            created = minari.create_dataset_from_buffers(
                dataset_id=name, buffer=buffers, env=spec, eval_env=spec, observation_space=observation_space,
                action_space=action_space, algorithm_name=str(dataset.info.get("recording", {}).get("policy")),
                author="qrkit export", description="Exported by qrkit from a qrkit dataset: "
                + json.dumps(provenance, sort_keys=True), jpeg_encoding=False,
                **({} if reference is None else {"ref_min_score": reference[0], "ref_max_score": reference[1]}))
    except BaseException as exc:
        if existing:  # what the failed export left goes, the previous dataset comes back
            shutil.rmtree(target, ignore_errors=True)
            os.replace(aside, target)
        if isinstance(exc, ValueError):
            raise ExportError(f"Minari refused {name!r}: {exc}") from None
        raise
    if existing:
        shutil.rmtree(aside)
    return created


def _episode(log: EpisodeLog, frame_stack: int) -> EpisodeBuffer:
    from minari.data_collector.episode_buffer import EpisodeBuffer

    # read with TRANSITION_TOPICS, which hold every column used here
    assert (log.frames is not None and log.goals is not None and log.actions is not None and log.rewards is not None
            and log.terminated is not None and log.truncated is not None)
    images = log.frames[stack_indices(len(log.frames), frame_stack)]  # (T + 1, S, H, W)
    return EpisodeBuffer(
        id=log.episode, seed=log.episode_seed,
        observations={"image": images, "scan": log.scans, "goal": log.goals.astype(np.float32)},
        actions=log.actions[1:].tolist(), rewards=log.rewards[1:].tolist(),
        terminations=log.terminated[1:].tolist(), truncations=log.truncated[1:].tolist())

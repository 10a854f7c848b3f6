"""Checkpoints that never run code: tensors and plain data only, loaded with weights_only=True."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

import qrkit
from qrkit.errors import QrkitError, check_format
from qrkit.log.dataset import fsync_directory

CHECKPOINT_FORMAT = "qrkit-checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(QrkitError):
    """A checkpoint is missing, damaged, foreign or from an incompatible version."""


def to_tensors(state: Any) -> Any:
    """numpy arrays → tensors, recursively (torch.load(weights_only=True) takes no numpy)."""
    if isinstance(state, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(state))
    if isinstance(state, dict):
        return {key: to_tensors(value) for key, value in state.items()}
    return state


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write atomically: a reader sees the old checkpoint or the new one, never a torn file."""
    payload = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
               "qrkit_version": qrkit.__version__, **to_tensors(payload)}
    temp = path.with_name(path.name + ".partial")
    with temp.open("wb") as stream:
        torch.save(payload, stream)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(temp, path)
    fsync_directory(path.parent)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint's contents; anything but a readable qrkit checkpoint raises CheckpointError."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except Exception as exc:  # torch raises many types for damaged or foreign files
        raise CheckpointError(f"{path}: not a loadable checkpoint ({type(exc).__name__}: {str(exc)[:120]})") from None
    check_format(payload, path, "checkpoint", CHECKPOINT_FORMAT, CHECKPOINT_VERSION, CheckpointError)
    return payload


def checkpoint_config(payload: dict[str, Any]):
    """The TrainConfig a checkpoint was trained with."""
    from qrkit.train.config import TrainConfig

    return TrainConfig.from_dict(json.loads(payload["config"]))


def save_weights(checkpoint: str | Path, out: str | Path, *, overwrite: bool = False) -> Path:
    """Write the online network of `checkpoint` with its config, seed and step alone: a small file
    that works wherever a checkpoint is a policy (eval, record, view), without the replay,
    optimizer or RNG states a resume needs."""
    payload = load_checkpoint(checkpoint)
    out = Path(out)
    if out.exists() and not overwrite:
        raise CheckpointError(f"{out}: exists; choose another --out or pass --overwrite")
    if not out.parent.is_dir():
        raise CheckpointError(f"{out}: no folder {out.parent} to write into")
    try:
        weights = {"config": str(payload["config"]), "seed": int(payload["seed"]), "step": int(payload["step"]),
                   "agent": {"online": dict(payload["agent"]["online"])}, "weights_only": True}
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{checkpoint}: not a trained agent's checkpoint (no {exc})") from None
    save_checkpoint(out, weights)
    return out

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
from qrkit.files import open_regular, output_file, replacing

CHECKPOINT_FORMAT = "qrkit-checkpoint"
CHECKPOINT_VERSION = 1
MAX_CHECKPOINT_BYTES = 1 << 33
"""8 GiB: a Table III camera run's checkpoint, replay included, is about 300 MB."""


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
    with replacing(path) as stream:
        torch.save(payload, stream)


def load_checkpoint(path: str | Path, *, inside: Path | None = None) -> dict[str, Any]:
    """The checkpoint's contents; anything but a readable qrkit checkpoint (a regular file within the
    folder `inside`, when given) raises CheckpointError."""
    path = Path(path)
    if not os.path.lexists(path):
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        with open_regular(path, limit=MAX_CHECKPOINT_BYTES, inside=inside, error=CheckpointError) as stream:
            payload = torch.load(stream, map_location="cpu", weights_only=True)
    except CheckpointError:
        raise
    except Exception as exc:  # torch raises many types for damaged or foreign files
        raise CheckpointError(f"{path}: not a loadable checkpoint ({type(exc).__name__}: {str(exc)[:120]})") from None
    check_format(payload, path, "checkpoint", CHECKPOINT_FORMAT, CHECKPOINT_VERSION, CheckpointError)
    return payload


def checkpoint_config(payload: dict[str, Any]):
    """The TrainConfig a checkpoint was trained with."""
    from qrkit.config import stored_sim_config
    from qrkit.train.config import TrainConfig

    try:
        data = json.loads(payload["config"])
    except (KeyError, TypeError, ValueError, RecursionError) as exc:
        raise CheckpointError(f"a checkpoint without a readable config ({type(exc).__name__}: {exc})") from None
    if isinstance(data, dict) and "sim" in data:
        data = {**data, "sim": stored_sim_config(data["sim"]).to_dict()}
    return TrainConfig.from_dict(data)


def save_weights(checkpoint: str | Path, out: str | Path, *, overwrite: bool = False) -> Path:
    """Write the online network of `checkpoint` with its config, seed and step alone: a small file
    that works wherever a checkpoint is a policy (eval, record, view), without the replay,
    optimizer or RNG states a resume needs."""
    from qrkit.agents.agent import build_network

    checkpoint = Path(checkpoint)
    payload = load_checkpoint(checkpoint)
    out = output_file(out, overwrite=overwrite)
    if out.exists() and out.samefile(checkpoint):
        raise CheckpointError(f"{out}: is the checkpoint itself; write the weights to another file")
    try:
        config = checkpoint_config(payload)
        online = payload["agent"]["online"]
        build_network(config.agent, config.sim).load_state_dict(online)  # strict: every tensor, right shapes
        weights = {"config": payload["config"], "seed": int(payload["seed"]), "step": int(payload["step"]),
                   "agent": {"online": online}, "weights_only": True}
    except (KeyError, TypeError, ValueError, RuntimeError, QrkitError) as exc:
        reason = f"no {exc}" if isinstance(exc, KeyError) else str(exc).splitlines()[0][:160]
        raise CheckpointError(f"{checkpoint}: not a trained agent's checkpoint ({reason})") from None
    save_checkpoint(out, weights)
    return out

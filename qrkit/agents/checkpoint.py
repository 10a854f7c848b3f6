"""Checkpoints that never run code: tensors and plain data only, loaded with weights_only=True."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

import qrkit
from qrkit.agents.config import AgentConfig
from qrkit.config import SimConfig, stored_sim_config
from qrkit.errors import ConfigError, QrkitError, check_format
from qrkit.files import TEMP_SUFFIX, open_regular, output_file, read_regular, replacing
from qrkit.typed import parse_dataclass

CHECKPOINT_FORMAT = "qrkit-checkpoint"
CHECKPOINT_VERSION = 1
MAX_CHECKPOINT_BYTES = 1 << 33
"""8 GiB: a Table III camera run's checkpoint, replay included, is about 300 MB."""


class CheckpointError(QrkitError):
    """A checkpoint is missing, damaged, foreign or from an incompatible version."""


CHECKPOINTS = "checkpoints"
LAST = "last"
CHECKPOINT_NAME = re.compile(r"step_\d{9,}\.pt(?:" + re.escape(TEMP_SUFFIX) + ")?")
"""checkpoints/step_N.pt, and its temporary while it is written."""


def last_checkpoint(run: Path) -> Path | None:
    """The checkpoint a run folder's `last` pointer names; the pointer may only name one of the run's
    own checkpoints (a pointer from a stranger's folder cannot lead elsewhere)."""
    pointer = run / LAST
    if not os.path.lexists(pointer):
        return None
    text = read_regular(pointer, limit=256, inside=run, error=CheckpointError).decode(errors="replace").strip()
    relative = Path(text)
    if relative.parent != Path(CHECKPOINTS) or not CHECKPOINT_NAME.fullmatch(relative.name) \
            or relative.name.endswith(TEMP_SUFFIX):
        raise CheckpointError(f"{pointer}: names {text[:80]!r}, not a checkpoint in {CHECKPOINTS}/")
    return run / relative


def read_checkpoint(path: str | Path) -> tuple[Path, dict[str, Any]]:
    """A checkpoint file, or a run folder meaning its last checkpoint (which must lie in the folder: a link
    in a stranger's run cannot lead elsewhere), and its contents (`load_checkpoint`)."""
    path = Path(path)
    if not path.is_dir():
        return path, load_checkpoint(path)
    checkpoint = last_checkpoint(path)
    if checkpoint is None:
        raise CheckpointError(f"{path}: a folder without a `{LAST}` pointer, not a run folder")
    return checkpoint, load_checkpoint(checkpoint, inside=path)


def to_tensors(state: Any) -> Any:
    """numpy arrays → tensors, recursively (torch.load(weights_only=True) takes no numpy)."""
    if isinstance(state, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(state))
    if isinstance(state, dict):
        return {key: to_tensors(value) for key, value in state.items()}
    return state


def check_tensors(given: Any, expected: dict[str, torch.Tensor], what: str) -> None:
    """Raise CheckpointError, naming the first tensor that differs, unless `given` holds exactly `expected`'s
    tensors, each with its shape and dtype, the floating ones finite (load_state_dict would take NaN weights
    without a word, and copy a wrong-shaped tensor's message over several lines)."""
    if not isinstance(given, dict):
        raise CheckpointError(f"{what}: not a set of tensors")
    missing, extra = [k for k in expected if k not in given], [str(k) for k in given if k not in expected]
    if missing or extra:
        raise CheckpointError(f"{what}: " + (f"no tensor {missing[0]}" if missing else f"a tensor {extra[0][:60]} "
                                             "that the network does not have"))
    for key, reference in expected.items():
        tensor = given[key]
        if not isinstance(tensor, torch.Tensor):
            raise CheckpointError(f"{what}: {key} is not a tensor")
        if tensor.shape != reference.shape or tensor.dtype != reference.dtype:
            raise CheckpointError(f"{what}: {key} is {tensor.dtype} {tuple(tensor.shape)}, the network's "
                                  f"{reference.dtype} {tuple(reference.shape)}")
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(f"{what}: {key} holds NaN or infinite values")


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write atomically: a reader sees the old checkpoint or the new one, never a torn file."""
    payload = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
               "qrkit_version": qrkit.__version__, **to_tensors(payload)}
    with replacing(path) as stream:
        try:
            torch.save(payload, stream)
        except RuntimeError as exc:  # torch's writer turns a failed write (a full disk) into "unexpected pos"
            free = shutil.disk_usage(path.parent).free
            raise CheckpointError(f"{path}: cannot write the checkpoint ({str(exc).splitlines()[0][:120]}; "
                                  f"{free / 1e6:.0f} MB free on its disk); the previous checkpoint is intact") from None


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


def trained_configs(payload: dict[str, Any]) -> tuple[SimConfig, AgentConfig]:
    """The task and the agent a checkpoint was trained with (its training config's `sim` and `agent`)."""
    try:
        data = json.loads(payload["config"])
    except (KeyError, TypeError, ValueError, RecursionError) as exc:
        raise CheckpointError(f"a checkpoint without a readable config ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise CheckpointError("a checkpoint whose config is not a training config")
    try:
        agent = parse_dataclass(AgentConfig, data.get("agent", {}), "agent.").validate()
        return stored_sim_config(data.get("sim", {})), agent
    except ConfigError as exc:
        raise CheckpointError(f"a checkpoint whose config is not valid ({exc})") from None


def save_weights(source: str | Path, out: str | Path, *, overwrite: bool = False) -> tuple[Path, Path]:
    """Write the online network of `source` (a checkpoint, or a run folder's last) with its config, seed and
    step alone: a small file that works wherever a checkpoint is a policy (eval, record, view), without the
    replay, optimizer or RNG states a resume needs. Returns the file written and the checkpoint read."""
    from qrkit.agents.agent import build_network

    checkpoint, payload = read_checkpoint(source)
    out = output_file(out, overwrite=overwrite)
    if out.exists() and out.samefile(checkpoint):
        raise CheckpointError(f"{out}: is the checkpoint itself; write the weights to another file")
    try:
        sim, agent = trained_configs(payload)
        online = payload["agent"]["online"]
        network = build_network(agent, sim)
        check_tensors(online, network.state_dict(), "its network")
        network.load_state_dict(online)
        weights = {"config": payload["config"], "seed": int(payload["seed"]), "step": int(payload["step"]),
                   "agent": {"online": online}, "weights_only": True}
    except (KeyError, TypeError, ValueError, RuntimeError, QrkitError) as exc:
        reason = f"no {exc}" if isinstance(exc, KeyError) else str(exc).splitlines()[0][:160]
        raise CheckpointError(f"{checkpoint}: not a trained agent's checkpoint ({reason})") from None
    save_checkpoint(out, weights)
    return out, checkpoint

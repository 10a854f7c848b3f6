"""Where a file came from: package versions and, when available, the git revision of qrkit."""

from __future__ import annotations

import functools
import os
import subprocess
from importlib import metadata
from pathlib import Path

import qrkit

# Set to a revision to record that one, or to the empty string to record none (the sample dataset
# does this so that it regenerates byte for byte at any later commit).
GIT_REVISION_ENV = "QRKIT_GIT_REVISION"


@functools.cache
def git_revision() -> str | None:
    """The commit qrkit runs from (with '-dirty' for local changes), or None outside a checkout."""
    if GIT_REVISION_ENV in os.environ:
        return os.environ[GIT_REVISION_ENV] or None
    source = Path(qrkit.__file__).resolve().parent
    try:
        revision = subprocess.run(
            ["git", "-C", str(source), "describe", "--always", "--dirty", "--abbrev=40"],
            capture_output=True, text=True, timeout=10,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return revision.stdout.strip() or None if revision.returncode == 0 else None


def provenance() -> dict[str, str]:
    """Versions that determine a recording's bytes, as strings (MCAP metadata values)."""
    info = {
        "qrkit_version": qrkit.__version__,
        "pybullet_version": metadata.version("pybullet"),
        "numpy_version": metadata.version("numpy"),
        "mcap_version": metadata.version("mcap"),
    }
    revision = git_revision()
    if revision:
        info["git_revision"] = revision
    return info

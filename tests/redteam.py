"""The hardening issue's red-team list, rerun as figures: how many inputs, how many tracebacks.

    python tests/redteam.py [--inputs 1400] [--seed 2] [--kills 23]

* a seeded mutation corpus (tests/untrusted.py) handed to every episode reader;
* `qrkit record --workers 2` killed with SIGKILL at random moments: how many datasets `qrkit info` then
  calls INVALID, whether `--resume` completes each one exactly, and whether a file of the user's in data/
  survives.

Not part of `make test` (minutes); `tests/test_untrusted.py` and `tests/test_kill.py` are its quick forms.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import random
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from killing import kill_when  # noqa: E402
from qrkit.log.dataset import EPISODES, read_rows  # noqa: E402
from qrkit.log.validate import inspect_dataset  # noqa: E402
from untrusted import mutations, read_everywhere  # noqa: E402

QRKIT = Path(sys.executable).parent / "qrkit"
RECORD = ["record", "--preset", "small", "--policy", "random", "--episodes", "12", "--seed", "7", "--workers", "2"]


def corpus(count: int, seed: int, folder: Path) -> None:
    bugs: collections.Counter = collections.Counter()
    refused = clean = 0
    started = time.monotonic()
    for k, (name, data) in enumerate(mutations(seed, count)):
        try:
            refused_here = bool(read_everywhere(data, folder / str(k)))
            refused += refused_here
            clean += not refused_here
        except Exception as exc:  # noqa: BLE001 - counting them is the point
            frame = traceback.extract_tb(exc.__traceback__)[-1]
            key = f"{type(exc).__name__} at {Path(frame.filename).name}:{frame.lineno}"
            if not bugs[key]:
                print(f"  {name}: {key}: {str(exc)[:120]}")
            bugs[key] += 1
    print(f"corpus: {count} inputs (seed {seed}) in {time.monotonic() - started:.0f} s: {sum(bugs.values())} "
          f"tracebacks, {refused} refused in one line, {clean} read cleanly by every reader")


def kills(count: int, folder: Path) -> None:
    whole = folder / "whole"
    subprocess.run([str(QRKIT), *RECORD, "--out", str(whole)], check=True, capture_output=True)
    expected = sorted(read_rows(whole), key=lambda row: row["episode"])
    rng = random.Random(0)
    invalid = mismatched = lost_user_files = 0
    for k in range(count):
        root = folder / f"killed-{k}"
        rows = rng.randrange(0, 10)
        with contextlib.suppress(AssertionError):  # it finished before the kill: nothing to learn from this one
            kill_when([str(QRKIT), *RECORD, "--out", str(root)],
                      lambda root=root, rows=rows: (root / EPISODES).exists()
                      and (root / EPISODES).read_text().count("\n") >= rows,
                      what="recording", poll=0.005)
        if not inspect_dataset(root).ok:
            invalid += 1
            print(f"  kill {k} (after {rows} rows): INVALID: {inspect_dataset(root).problems[:2]}")
        (root / "data").mkdir(parents=True, exist_ok=True)
        (root / "data" / "README.txt").write_text("the user's")
        subprocess.run([str(QRKIT), *RECORD, "--out", str(root), "--resume"], check=True, capture_output=True)
        if sorted(read_rows(root), key=lambda row: row["episode"]) != expected:
            mismatched += 1
        lost_user_files += (root / "data" / "README.txt").read_text() != "the user's"
    print(f"kills: {count} SIGKILLs of `record --workers 2`: {invalid} INVALID datasets, {mismatched} resumed "
          f"datasets unlike the uninterrupted one, {lost_user_files} user files lost")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", type=int, default=1400)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--kills", type=int, default=23)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        corpus(args.inputs, args.seed, Path(folder) / "corpus")
        kills(args.kills, Path(folder) / "kills")


if __name__ == "__main__":
    main()

"""Longer fuzzing of every episode reader with atheris (coverage-guided, libFuzzer).

    pip install atheris
    python tests/fuzz_readers.py -atheris_runs=100000 [-max_len=200000] [CORPUS_DIR]

Each input is one episode file, handed to every reader as `untrusted.read_everywhere` does; the
seeds are the sample episode and the seeded mutation corpus that `make test` runs
(tests/test_untrusted.py). A crash is any exception other than qrkit's one-line errors; libFuzzer
writes the input that caused it to crash-<sha1>. Not part of `make test` (it runs until stopped).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports():
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from untrusted import GOOD, mutations, read_everywhere

_FOLDER = Path(tempfile.mkdtemp(prefix="qrkit-fuzz-"))


def one_input(data: bytes) -> None:
    read_everywhere(data, _FOLDER)


def main() -> None:
    corpus = [arg for arg in sys.argv[1:] if not arg.startswith("-")]
    if corpus and not any(Path(c).iterdir() for c in corpus if Path(c).is_dir()):
        for k, (name, data) in enumerate([("good", GOOD.read_bytes()), *mutations(0, 200)]):
            (Path(corpus[0]) / f"{k:04d}-{name}").write_bytes(data)  # seed an empty corpus folder
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()

"""docs/api.md's examples run as written, in one namespace, from the repository root."""

from __future__ import annotations

import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_python_block_of_the_api_page_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs/api.md").read_text(), flags=re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    previous = os.getcwd()
    os.chdir(ROOT)
    try:
        for block in blocks:
            exec(compile(block, "docs/api.md", "exec"), namespace)  # noqa: S102 - the page's own examples
    finally:
        os.chdir(previous)
    printed = capsys.readouterr().out
    assert "4 episodes of a 10.0 m world" in printed and "[1, 2, 3]" in printed
    assert "torch.Size([32, 4, 80, 80]) torch.uint8" in printed
    assert "4 [2, 3, 0, 1]" in printed and "2 1" in printed  # merge, filter, split
    assert "ahead 3 3" in printed  # a policy object beside a built-in one

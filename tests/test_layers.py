"""Imports run one way: each part of qrkit imports only parts below it (docs/architecture.md).

    base (errors, palette, malloc, seeding, parallel, provenance, numbers) → files → config
      → sim → log → agents, interop → rollout → train, eval → sweep → view

The CLI (cli/) sits above them all and the library never imports it. Imports inside functions count
too: a lazy import still ties the layers together.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = [
    {"errors", "palette", "malloc", "seeding", "parallel", "provenance", "numbers", "schemas"},
    {"files", "kernels"},
    {"config"},
    {"sim"},
    {"log"},
    {"agents", "interop"},
    {"rollout"},
    {"train", "eval"},
    {"sweep"},
    {"view"},
]
RANK = {part: rank for rank, parts in enumerate(LAYERS) for part in parts}


def part_of(module: str) -> str | None:
    """`qrkit.log.reader` → "log"; None for `qrkit` itself and for anything outside qrkit."""
    pieces = module.split(".")
    return pieces[1] if pieces[0] == "qrkit" and len(pieces) > 1 else None


def imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def test_every_library_module_has_a_layer():
    parts = {p.stem if p.is_file() else p.name for p in (ROOT / "qrkit").iterdir()
             if p.name != "__init__.py" and (p.suffix == ".py" or (p / "__init__.py").exists())}
    assert parts - RANK.keys() == set(), "give each new part of qrkit a layer here and in docs/architecture.md"


def test_imports_run_one_way():
    wrong = []
    for path in sorted((ROOT / "qrkit").rglob("*.py")):
        source = path.relative_to(ROOT / "qrkit").parts[0].removesuffix(".py")
        if source == "__init__":
            continue
        for line, module in imports(path):
            target = part_of(module)
            if module.startswith("qrkit_cli"):
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports the CLI ({module})")
            elif target is not None and target != source and RANK[target] >= RANK[source]:
                wrong.append(f"{path.relative_to(ROOT)}:{line}: {source} imports {module} ({target} is not below it)")
    assert not wrong, "\n".join(wrong)

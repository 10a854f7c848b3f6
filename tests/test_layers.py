"""Imports run one way: each part of qrkit imports only parts below it (docs/architecture.md).

    registration → base (errors, palette, malloc, seeding, parallel, provenance, numbers) → files, typed → config
      → sim → log → agents, interop → rollout → eval → train → sweep → view

The CLI (cli/) sits above them all and the library never imports it. Imports inside functions count
too: a lazy import still ties the layers together.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = [
    {"registration"},  # what `import qrkit` loads: the env's name for Gymnasium, nothing of qrkit's
    {"errors", "palette", "malloc", "seeding", "parallel", "provenance", "numbers", "schemas"},
    {"files", "kernels", "typed"},
    {"config"},
    {"sim"},
    {"log"},
    {"agents", "interop"},
    {"rollout"},
    {"eval"},
    {"train"},  # a run evaluates itself while it trains (eval_episodes)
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


def eager_imports(path: Path) -> list[str]:
    """The modules a file imports as it loads (its top level; not inside functions or `if TYPE_CHECKING`)."""
    found = []
    for node in ast.parse(path.read_text(), str(path)).body:
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append(node.module)
    return found


PACKAGE = [part_of(module) for module in eager_imports(ROOT / "qrkit" / "__init__.py") if part_of(module)]
"""What a bare `import qrkit` loads: a module that imports qrkit imports these parts too."""


def test_imports_run_one_way():
    wrong = []
    for path in sorted((ROOT / "qrkit").rglob("*.py")):
        source = path.relative_to(ROOT / "qrkit").parts[0].removesuffix(".py")
        if source == "__init__":
            continue
        for line, module in imports(path):
            targets = PACKAGE if module == "qrkit" else [part_of(module)]
            if module.startswith("qrkit_cli"):
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports the CLI ({module})")
            for target in targets:
                if target is not None and target != source and RANK[target] >= RANK[source]:
                    wrong.append(f"{path.relative_to(ROOT)}:{line}: {source} imports {module} ({target} is not "
                                 "below it)")
    assert not wrong, "\n".join(wrong)


def test_import_qrkit_loads_only_the_base_and_registers_the_env():
    import subprocess
    import sys

    code = ("import sys, qrkit, gymnasium; print(sorted(m for m in sys.modules if m.startswith('qrkit.')), "
            "'qrkit/Nav-v0' in gymnasium.registry, 'pybullet' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['qrkit.registration'] True False"
    assert all(RANK[part] == 0 for part in PACKAGE)

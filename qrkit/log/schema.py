"""ROS 2 schema text for MCAP: a type's own .msg definition followed by its dependencies.

The layout is the one ROS 2 bag writers use (and `rosbags` generates): the type's definition,
then for each dependency in depth-first order of first use, a line of 80 '=', a line
'MSG: pkg/Type' and that type's definition.
"""

from __future__ import annotations

import functools
from importlib import resources

_PRIMITIVES = {
    "bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
    "float32", "float64", "string", "wstring",
}
_SEPARATOR = "=" * 80


@functools.cache
def definition(type_name: str) -> str:
    """The .msg text of `pkg/msg/Type` as shipped in qrkit.schemas."""
    package, _, name = type_name.split("/")
    return resources.files("qrkit.schemas").joinpath(package, "msg", f"{name}.msg").read_text()


def _field_types(type_name: str) -> list[str]:
    """Complex field types of a definition, as 'pkg/msg/Type', in order."""
    package = type_name.split("/")[0]
    found = []
    for line in definition(type_name).splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) < 2 or "=" in "".join(tokens[1:]):
            continue  # blank, comment, or a constant (NAME=value)
        base = tokens[0].split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        pkg, _, name = base.rpartition("/")
        found.append(f"{pkg or package}/msg/{name}")
    return found


def _dependencies(type_name: str) -> list[str]:
    order: list[str] = []

    def visit(name: str) -> None:
        for dep in _field_types(name):
            if dep not in order:
                order.append(dep)
                visit(dep)

    visit(type_name)
    return order


@functools.cache
def schema_text(type_name: str) -> str:
    """The full ros2msg schema of `type_name`, dependencies embedded."""
    parts = [definition(type_name).rstrip("\n")]
    for dep in _dependencies(type_name):
        package, _, name = dep.split("/")
        parts += [_SEPARATOR, f"MSG: {package}/{name}", definition(dep).rstrip("\n")]
    return "\n".join(parts) + "\n"

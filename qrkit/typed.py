"""The strict typed parser: nested JSON-like data → dataclasses, and dataclasses → that data again.

Configs, eval reports and sweep specs are dataclasses read through `parse_dataclass`, so a
file that does not hold what its type says is one `ConfigError` naming the field (``aggregate.random.spl:
expected a finite number, got 'x'``), never a KeyError three modules later. The hints it understands: the
dataclasses themselves, str, bool, int, float, `Any` (kept as it is), `tuple[X, ...]` and fixed tuples,
`list[X]`, `dict[str, X]`, and unions such as `X | None` or `list[int] | SeedRange`, where the arm is chosen by
the value's kind (null, list, mapping, string, number): a union may hold one arm of each kind, int | float
excepted (an integer stays one). A field whose JSON key is not a Python name (``return``)
names it in its metadata: `field(metadata={KEY: "return"})`. `plain` writes a dataclass back under those keys.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

from qrkit.errors import ConfigError

KEY = "key"
"""Field metadata: the field's key in the data, where it differs from the field's name."""


_SHORT_INT = 10**20


def shown(value: Any) -> str:
    """A value as an error message shows it: as the file writes it, and short (a value may be a
    stranger's megabyte string, a key with a newline, or lists nested a thousand deep). A list is written out
    only when it holds at most 4 plain values."""
    if isinstance(value, (list, tuple)):
        if len(value) <= 4 and not any(isinstance(item, (list, tuple, dict)) for item in value):
            return "[" + ", ".join(map(shown, value)) + "]"
        return f"a list of {len(value)} values"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, dict):
        return f"a mapping of {len(value)} keys"
    if isinstance(value, str):
        text = repr(value)
        return text if len(text) <= 42 else f"{text[:40]}… ({len(value)} characters)"
    if isinstance(value, int):
        return str(value) if -_SHORT_INT < value < _SHORT_INT else "an integer of more than 20 digits"
    if isinstance(value, float):
        return repr(value)
    return f"a {type(value).__name__} value"


def key_shown(key: str) -> str:
    """A mapping's key in a field path: as it is when plain, else as `shown` writes it (one line, short)."""
    return key if key.isprintable() and len(key) <= 40 else shown(key)


def data_key(f: dataclasses.Field[Any]) -> str:
    return str(f.metadata.get(KEY, f.name))


def parse_dataclass(cls: type, data: Any, prefix: str = "") -> Any:
    """Strictly build dataclass `cls` from nested data; `prefix` names the field path in errors. A key that is
    missing takes the field's default; a field without one must be given."""
    where = prefix.rstrip(".") or "config"
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {shown(data)}")
    hints = typing.get_type_hints(cls)
    fields = {data_key(f): f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted((key for key in set(data) - set(fields)), key=str)
    if unknown:
        key = unknown[0]
        raise ConfigError(f"{prefix}{key_shown(key) if isinstance(key, str) else shown(key)}: unknown key "
                          f"(known: {', '.join(sorted(fields))})")
    for key, f in fields.items():
        if key not in data and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{prefix}{key}: missing")
    values = {fields[key].name: _parse_value(hints[fields[key].name], value, f"{prefix}{key}")
              for key, value in data.items()}
    return cls(**values)


def plain(value: Any) -> Any:
    """A dataclass (or anything holding them) as plain JSON-able data, under the fields' data keys."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {data_key(f): plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {key: plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(item) for item in value]
    return value


def _parse_value(hint: Any, value: Any, name: str) -> Any:
    origin = typing.get_origin(hint)
    if hint is Any:
        return value
    if origin is typing.Union or origin is types.UnionType:
        return _parse_union(typing.get_args(hint), value, name)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return parse_dataclass(hint, value, name + ".")
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {shown(value)}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true or false, got {shown(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {shown(value)}")
        return value
    if hint is float:
        return _finite(value, name)
    if origin in (tuple, list):
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name}: expected a list, got {shown(value)}")
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            items = [_parse_value(args[0], item, f"{name}[{i}]") for i, item in enumerate(value)]
            return items if origin is list else tuple(items)
        if len(value) != len(args):  # a fixed tuple[X, Y] (e.g. a [v, w] pair)
            raise ConfigError(f"{name}: expected a list of {len(args)} values, got {shown(value)}")
        return tuple(_parse_value(arg, item, name) for arg, item in zip(args, value))
    if origin is dict:
        key_type, item_type = typing.get_args(hint)
        if key_type is not str:
            raise TypeError(f"unsupported mapping {hint!r} for {name}: keys are strings in JSON")  # a bug
        if not isinstance(value, dict):
            raise ConfigError(f"{name}: expected a mapping, got {shown(value)}")
        parsed = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise ConfigError(f"{name}: a key {shown(key)} that is not a string")
            parsed[key] = _parse_value(item_type, item, f"{name}.{key_shown(key)}")
        return parsed
    raise TypeError(f"unsupported type {hint!r} for {name}")  # a bug, not user input


def _finite(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name}: expected a finite number, got {shown(value)}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise ConfigError(f"{name}: expected a finite number, got {str(value)[:20]}")
    return number


def _kind(hint: Any) -> str:
    """Which kind of JSON value an arm of a union takes."""
    origin = typing.get_origin(hint)
    if hint is type(None):
        return "null"
    if origin in (list, tuple):
        return "list"
    if origin is dict or (isinstance(hint, type) and dataclasses.is_dataclass(hint)):
        return "mapping"
    if hint is str:
        return "string"
    if hint is bool:
        return "boolean"
    if hint in (int, float):
        return "number"
    raise TypeError(f"unsupported union arm {hint!r}")  # a bug, not user input


def _value_kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, (list, tuple)):
        return "list"
    if isinstance(value, dict):
        return "mapping"
    if isinstance(value, str):
        return "string"
    if isinstance(value, bool):
        return "boolean"
    return "number" if isinstance(value, (int, float)) else "other"


def _parse_union(arms: tuple[Any, ...], value: Any, name: str) -> Any:
    kind = _value_kind(value)
    matching = [arm for arm in arms if _kind(arm) == kind]
    if not matching:
        kinds = " or ".join(dict.fromkeys("null" if arm is type(None) else _kind(arm) for arm in arms))
        raise ConfigError(f"{name}: expected a {kinds}, got {shown(value)}")
    if len(matching) > 1:
        if set(matching) != {int, float}:
            raise TypeError(f"the union for {name} has two arms of the kind {kind}")  # a bug, not user input
        matching = [int] if isinstance(value, int) else [float]
    return None if value is None else _parse_value(matching[0], value, name)

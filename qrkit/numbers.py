"""The numbers qrkit reads back from JSON: every one checked for range where it is parsed.

Python's json module reads any integer (a 400-digit one too) and any float up to 1.8e308. Neither is a
number qrkit wrote: the first overflows as soon as numpy or a float sees it, the second turns a mean into
infinity. So every JSON file qrkit reads (reports, curves, specs, run configs, metrics rows, dataset
indexes) is parsed by `loads`, which refuses such numbers in one line naming the field.
"""

from __future__ import annotations

import json
import math
from typing import Any

JSON_LIMITS: dict[str, tuple[float, str]] = {
    "integer": (2**63 - 1, "every count, step and seed qrkit writes fits in int64, as numpy holds it"),
    "float": (1e15, "far above any length, return, loss, rate or time in seconds qrkit writes; "
                    "a sum of 10^8 of them stays finite"),
}
MAX_INT = int(JSON_LIMITS["integer"][0])
MAX_FLOAT = JSON_LIMITS["float"][0]


def loads(text: str | bytes, *, any_float: bool = False) -> Any:
    """`json.loads(text)`, refusing duplicate keys and, anywhere in the value, an integer beyond `JSON_LIMITS`
    and a float beyond them or not finite; with `any_float` every float is kept (a training's metrics rows
    measure what it did, and a diverged loss is NaN or 1e30).

    Raises ValueError (json.JSONDecodeError for bad syntax) whose message names the field, e.g.
    `per_episode.scripted[3].path_length: an integer of 1333 bits, beyond ±9223372036854775807`.
    """
    hooks: dict[str, Any] = {"parse_int": _int} if any_float else {
        "parse_int": _int, "parse_float": _float, "parse_constant": _constant}
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates, **hooks)
    except _OutOfRange:  # parsed again to name the field: only a file with a bad number pays for it
        value = json.loads(text, object_pairs_hook=_no_duplicates)
        raise ValueError(first_bad_number(value, any_float) or "a number out of range") from None


class _OutOfRange(Exception):
    """A number beyond `JSON_LIMITS`, raised from inside the parser."""


def _int(text: str) -> int:
    value = int(text)
    if abs(value) > MAX_INT:
        raise _OutOfRange
    return value


def _float(text: str) -> float:
    value = float(text)
    if not abs(value) <= MAX_FLOAT:  # also false for NaN
        raise _OutOfRange
    return value


def _constant(text: str) -> float:
    raise _OutOfRange  # NaN, Infinity, -Infinity


def is_count(value: Any) -> bool:
    """A non-negative integer (JSON's true and false are ints to Python, not counts)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object whose keys are each given once (json keeps the last of two without a word)."""
    data: dict[str, Any] = {}
    for key, value in pairs:
        if key in data:
            raise ValueError(f"the key {key!r} is given twice in one object")
        data[key] = value
    return data


def _problem(item: Any, any_float: bool) -> str | None:
    """Why a parsed number is out of range; None for one in range, or for anything but a number."""
    if isinstance(item, bool) or not isinstance(item, (int, float)):
        return None
    if isinstance(item, int):
        return f"an integer of {item.bit_length()} bits, beyond ±{MAX_INT}" if abs(item) > MAX_INT else None
    if any_float:
        return None
    if not math.isfinite(item):
        return f"{item}, not a finite number"
    return f"{item:g}, beyond ±{MAX_FLOAT:g} ({JSON_LIMITS['float'][1]})" if abs(item) > MAX_FLOAT else None


def first_bad_number(value: Any, any_float: bool = False) -> str | None:
    """Where the first out-of-range number is, and why, walking without recursion (deep files are fine);
    paths are spelled only for containers, so a long list of numbers costs a check per number."""
    stack: list[tuple[str, Any]] = [("", value)]
    while stack:
        where, item = stack.pop()
        children = item.items() if isinstance(item, dict) else enumerate(item) if isinstance(item, list) else None
        if children is None:
            problem = _problem(item, any_float)
            if problem is not None:
                return f"{where or 'the value'}: {problem}"
            continue
        for key, child in children:
            if isinstance(child, (dict, list)):
                stack.append((f"{where}[{key}]" if isinstance(key, int) else f"{where}.{key}" if where else key, child))
            elif (problem := _problem(child, any_float)) is not None:
                name = f"{where}[{key}]" if isinstance(key, int) else f"{where}.{key}" if where else key
                return f"{name}: {problem}"
    return None


def why_unreadable(exc: BaseException) -> str:
    """A parser's error on one line, without Python's advice for a number of over 4300 digits (it names a
    function the user cannot call)."""
    return " ".join(str(exc).split()).split("; use sys.set_int_max_str_digits")[0]

"""The strict typed parser: every hint it supports, read strictly, each mistake one line naming the field."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest

from qrkit.errors import ConfigError
from qrkit.typed import KEY, parse_dataclass, plain


@dataclass(frozen=True)
class Span:
    start: int
    count: int


@dataclass(frozen=True)
class Record:
    name: str
    total: float = field(metadata={KEY: "return"})
    seeds: list[int] | Span
    scores: dict[str, float | None]
    interval: tuple[float, float] | None = None
    tags: list[str] = field(default_factory=list)
    extra: Any = None


GOOD = {"name": "a", "return": 1, "seeds": [1, 2], "scores": {"x": 0.5, "y": None}, "interval": [0, 1.5],
        "extra": {"kept": ["as", "is"]}}


def test_each_hint_is_read_and_written_back_under_its_key():
    record = parse_dataclass(Record, GOOD)
    assert record == Record("a", 1.0, [1, 2], {"x": 0.5, "y": None}, (0.0, 1.5), [], {"kept": ["as", "is"]})
    assert isinstance(record.total, float) and isinstance(record.interval, tuple)
    assert plain(record) == {**GOOD, "return": 1.0, "interval": [0.0, 1.5], "tags": []}
    assert parse_dataclass(Record, {**GOOD, "seeds": {"start": 3, "count": 2}}).seeds == Span(3, 2)


@pytest.mark.parametrize("change, message", [
    ({"seeds": "all"}, "seeds: expected a list or mapping, got 'all'"),
    ({"seeds": {"start": 1}}, "seeds.count: missing"),
    ({"seeds": [1, True]}, "seeds[1]: expected an integer, got true"),
    ({"scores": {"x": "high"}}, "scores.x: expected a number or null, got 'high'"),
    ({"scores": [1]}, "scores: expected a mapping, got [1]"),
    ({"interval": [1.0]}, "interval: expected a list of 2 values"),
    ({"interval": 3}, "interval: expected a list or null, got 3"),
    ({"return": float("nan")}, "return: expected a finite number"),
    ({"total": 1.0}, "total: unknown key (known: extra, interval, name, return, scores, seeds, tags)"),
    ({"name": None}, "name: expected a string, got null"),
])
def test_a_value_that_is_not_its_type_is_one_error_naming_the_field(change, message):
    with pytest.raises(ConfigError) as error:
        parse_dataclass(Record, {**GOOD, **change}, "record.")
    assert str(error.value).startswith(f"record.{message}"), str(error.value)


def test_a_field_without_a_default_must_be_given():
    data = dict(GOOD)
    del data["return"]
    with pytest.raises(ConfigError, match=r"^return: missing$"):
        parse_dataclass(Record, data)

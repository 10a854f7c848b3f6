"""Little-endian CDR, as ROS 2 (XCDR1, 'cdr' in MCAP) writes it, built with struct and numpy.

A payload is a 4-byte encapsulation header (00 01 00 00: plain CDR, little-endian) followed by the
fields, each aligned to its own size counted from the end of that header. Strings are a uint32
length that includes the terminating NUL, then the bytes and the NUL; sequences are a uint32 count
then the elements; fixed arrays have no count.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from qrkit.errors import QrkitError

ENCAPSULATION = b"\x00\x01\x00\x00"


class CdrDecodeError(QrkitError):
    """A payload is not valid little-endian CDR for the expected type."""


# A message type is described by its flattened fields: (name, kind) with kind a little-endian
# numpy type code ("<u4", "<f8", "?", "u1", …), "string", "seq:<code>" (a sequence of
# primitives) or "<code>[n]" (a fixed array of n).

Field = tuple[str, str]
Columns = dict[str, Any]
"""Decoded fields by name, each a numpy array (numbers) or a list of str (strings): typed Any, as the
field's kind, which the caller knows, says which."""

_STRUCT_CODES = {"<i4": "i", "<u4": "I", "<f4": "f", "<f8": "d", "u1": "B", "?": "?"}


@functools.cache
def _numeric(kind: str) -> np.dtype:
    return np.dtype(kind[4:] if kind.startswith("seq:") else kind.partition("[")[0])


@functools.cache
def _packer(fields: tuple[Field, ...], sizes: tuple[int, ...]) -> struct.Struct:
    """One struct for a whole payload, given the byte size of each string and array field."""
    fmt, offset = ["<4s"], 0  # offset counts from the end of the encapsulation header
    sizes_left = iter(sizes)

    def pad(alignment: int) -> None:
        nonlocal offset
        gap = -offset % alignment
        if gap:
            fmt.append(f"{gap}x")
            offset += gap

    for _, kind in fields:
        if kind in _STRUCT_CODES:
            itemsize = np.dtype(kind).itemsize
            pad(itemsize)
            fmt.append(_STRUCT_CODES[kind])
            offset += itemsize
            continue
        size = next(sizes_left)
        if kind == "string" or kind.startswith("seq:"):
            pad(4)
            fmt.append("I")
            offset += 4
        if kind != "string" and size:
            pad(_numeric(kind).itemsize)
        fmt.append(f"{size}s")
        offset += size
    return struct.Struct("".join(fmt))


def encode(fields: tuple[Field, ...], values: list) -> bytes:
    """One payload from `values` in field order: numbers, str for strings, numpy arrays for arrays."""
    args: list[bytes | int | float] = [ENCAPSULATION]  # struct.pack's values
    sizes = []
    for (name, kind), value in zip(fields, values, strict=True):
        if kind in _STRUCT_CODES:
            args.append(value)
        elif kind == "string":
            data = value.encode() + b"\x00"
            args += (len(data), data)
            sizes.append(len(data))
        else:
            array = np.asarray(value, dtype=_numeric(kind))
            if not kind.startswith("seq:") and array.size != int(kind.partition("[")[2][:-1]):
                raise ValueError(f"{name}: expected {kind}, got {array.size} values")
            data = array.tobytes()
            if kind.startswith("seq:"):
                args.append(array.size)
            args.append(data)
            sizes.append(len(data))
    return _packer(fields, tuple(sizes)).pack(*args)


# -- Decoding --------------------------------------------------------------------------------
# `decode_columns` decodes many payloads of one type at once: payloads with the same length and
# the same string and sequence lengths (every message on a qrkit channel but the last step's)
# share one layout, and each field is then one strided numpy slice of the stacked payloads.
@dataclass(frozen=True)
class _Slot:
    name: str
    kind: str
    length_at: int | None  # offset of the uint32 length of a string or sequence
    data_at: int
    count: int  # elements; for strings the byte length including the NUL
    dtype: np.dtype | None  # None for strings


def _walk(fields: tuple[Field, ...], data: bytes) -> list[_Slot]:
    """Where each field of one payload lies."""
    if len(data) < 4 or data[:4] != ENCAPSULATION:
        raise CdrDecodeError("not a little-endian CDR payload (bad encapsulation header)")
    offset, slots = 4, []
    for name, kind in fields:
        length_at = None
        if kind == "string" or kind.startswith("seq:"):
            length_at = offset + (-(offset - 4) % 4)
            if length_at + 4 > len(data):
                raise CdrDecodeError(f"{name}: CDR payload ends early")
            count = struct.unpack_from("<I", data, length_at)[0]
            offset = length_at + 4
        if kind == "string":
            if count == 0 or offset + count > len(data):
                raise CdrDecodeError(f"{name}: bad CDR string length")
            slots.append(_Slot(name, kind, length_at, offset, count, None))
            offset += count
            continue
        dtype = _numeric(kind)
        if length_at is None:
            _, _, rest = kind.partition("[")
            count = int(rest[:-1]) if rest else 1
        if count:
            offset += -(offset - 4) % dtype.itemsize
        slots.append(_Slot(name, kind, length_at, offset, count, dtype))
        offset += count * dtype.itemsize
        if offset > len(data):
            raise CdrDecodeError(f"{name}: CDR payload ends early")
    return slots


def decode_columns(fields: tuple[Field, ...], payloads: list[bytes]) -> Columns:
    """Each field of every payload: scalars as (N,), arrays as (N, count), strings as lists."""
    if not payloads:
        return {name: _empty_column(kind) for name, kind in fields}
    # Payloads with the same length and the same string and sequence lengths share one layout.
    by_size: dict[int, list[int]] = {}
    for index, payload in enumerate(payloads):
        by_size.setdefault(len(payload), []).append(index)
    parts, order = [], []
    for indices in by_size.values():
        table = np.frombuffer(b"".join(payloads[i] for i in indices), dtype=np.uint8).reshape(len(indices), -1)
        pending = np.asarray(indices)
        while len(pending):  # one pass per distinct set of string and sequence lengths
            slots = _walk(fields, payloads[pending[0]])
            same = np.ones(len(table), dtype=bool)
            for slot in slots:
                if slot.length_at is not None:
                    column = table[:, slot.length_at : slot.length_at + 4]
                    same &= (column == column[0]).all(axis=1)
            parts.append(_slice(slots, table[same]))
            order += pending[same].tolist()
            table, pending = table[~same], pending[~same]
    if len(parts) == 1:
        return parts[0]
    inverse = np.argsort(np.asarray(order), kind="stable")
    columns: dict[str, np.ndarray | list[str]] = {}
    for name, kind in fields:
        if kind == "string":
            joined = [value for part in parts for value in part[name]]
            columns[name] = [joined[i] for i in inverse]
        else:
            columns[name] = np.concatenate([part[name] for part in parts])[inverse]
    return columns


def _empty_column(kind: str) -> np.ndarray | list[str]:
    if kind == "string":
        return []
    if kind.startswith("seq:"):
        return np.zeros((0, 0), _numeric(kind))
    _, _, rest = kind.partition("[")
    return np.zeros((0, int(rest[:-1])) if rest else 0, _numeric(kind))


def _slice(slots: list[_Slot], table: np.ndarray) -> dict[str, np.ndarray | list[str]]:
    columns: dict[str, np.ndarray | list[str]] = {}
    for slot in slots:
        if slot.dtype is None:
            end = slot.data_at + slot.count - 1  # the NUL terminator's offset
            if (table[:, end] != 0).any():
                raise CdrDecodeError(f"{slot.name}: CDR string without its NUL terminator")
            text = table[:, slot.data_at : end]
            try:
                if (text == text[0]).all():  # frame ids and the like: decode once
                    columns[slot.name] = [text[0].tobytes().decode()] * len(table)
                else:
                    columns[slot.name] = [row.tobytes().decode() for row in text]
            except UnicodeDecodeError:
                raise CdrDecodeError(f"{slot.name}: CDR string is not UTF-8") from None
            continue
        raw = table[:, slot.data_at : slot.data_at + slot.count * slot.dtype.itemsize]
        # Bytes (image data) stay a strided view of the table; wider types need contiguous rows to view.
        values = raw.view(slot.dtype) if slot.dtype.itemsize == 1 else np.ascontiguousarray(raw).view(slot.dtype)
        scalar = slot.length_at is None and "[" not in slot.kind
        columns[slot.name] = values[:, 0] if scalar else values
    return columns

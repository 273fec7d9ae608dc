"""Exact CDR (XCDR1) length of an rclpy message, to cut rmw's over-allocation off its payload.

Why this exists: with ros-rclpy 7.1.6 / rmw_fastrtps 8.4, `rclpy.serialization.serialize_message`
returns `get_serialized_size()` bytes, an upper bound: every empty sequence of 8-byte elements
(JointState velocity/effort, ParameterValue arrays) adds alignment that is never written, so the
payload ends in up to 8 bytes of uninitialized memory. Payloads received over DDS (what rosbag2
records) have the exact length, strict readers (rosbags) reject the longer ones, and the garbage
should not land in files. The CDR bytes themselves still come from rclpy; this module only computes
where they end, from the field layout in msg_defs/ (schema.fields).

Only types with a sequence of 8-byte primitives somewhere can be over-allocated; for all others
`needs_trim()` is False and no walk happens.
"""
from __future__ import annotations

import functools
from typing import Any

from tyre_node.bag import schema

_PRIMITIVE_SIZE = {2: 1, 3: 1, 4: 2, 5: 2, 6: 4, 7: 4, 8: 8, 9: 8, 10: 4, 11: 8, 13: 1, 15: 1, 16: 1}
_STRING_IDS = {17, 21}
_NESTED = 1
_ARRAY, _BOUNDED, _SEQUENCE = 48, 96, 144
_HEADER = 4  # CDR encapsulation; alignment counts from after it


class _Field:
    __slots__ = ("name", "base", "container", "capacity", "nested")

    def __init__(self, spec: schema.FieldSpec) -> None:
        self.name = spec.name
        offset = 0
        for candidate in (_SEQUENCE, _BOUNDED, _ARRAY):
            if spec.type_id > candidate:
                offset = candidate
                break
        self.base = spec.type_id - offset
        self.container = offset  # 0 scalar, 48 array, 96/144 sequence
        self.capacity = spec.capacity
        self.nested = spec.nested_type_name


@functools.lru_cache(maxsize=None)
def _plan(type_name: str) -> tuple[_Field, ...]:
    return tuple(_Field(s) for s in schema.fields(type_name))


@functools.lru_cache(maxsize=None)
def needs_trim(type_name: str) -> bool:
    """True if rmw may over-allocate this type (it has a sequence of 8-byte primitives)."""
    for field in _plan(type_name):
        if field.container in (_BOUNDED, _SEQUENCE) and _PRIMITIVE_SIZE.get(field.base) == 8:
            return True
        if field.base == _NESTED and needs_trim(field.nested):
            return True
    return False


def _align(pos: int, size: int) -> int:
    return pos + (-pos % size)


def _scalar(pos: int, base: int, nested: str, value: Any) -> int:
    if base in _STRING_IDS:
        pos = _align(pos, 4)
        return pos + 4 + len(value.encode("utf-8")) + 1
    if base == _NESTED:
        return _struct(pos, nested, value)
    size = _PRIMITIVE_SIZE.get(base)
    if size is None:
        raise TypeError(f"type id {base} not supported")
    return _align(pos, size) + size


def _struct(pos: int, type_name: str, msg: Any) -> int:
    for field in _plan(type_name):
        value: Any = getattr(msg, field.name, 0) if field.name != "structure_needs_at_least_one_member" else 0
        if field.container == 0:
            pos = _scalar(pos, field.base, field.nested, value)
            continue
        if field.container != _ARRAY:
            pos = _align(pos, 4) + 4
        count = len(value)
        size = _PRIMITIVE_SIZE.get(field.base)
        if size is not None:  # primitive elements: one alignment, then packed
            if count:
                pos = _align(pos, size) + size * count
        else:
            for item in value:
                pos = _scalar(pos, field.base, field.nested, item)
    return pos


def serialized_length(type_name: str, msg: Any) -> int:
    """Exact CDR length of msg including the 4-byte encapsulation header."""
    return _HEADER + _struct(0, schema.normalize_type_name(type_name), msg)


def trim(type_name: str, msg: Any, data: bytes) -> bytes:
    """data cut to the exact length when rmw over-allocated it (never lengthened)."""
    if not needs_trim(type_name):
        return data
    exact = serialized_length(type_name, msg)
    return data[:exact] if exact < len(data) else data

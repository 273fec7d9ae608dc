"""Exact CDR (XCDR1) length of an rclpy message, to cut rmw's over-allocation off its payload.

Why this exists: with ros-rclpy 7.1.6 / rmw_fastrtps 8.4, `rclpy.serialization.serialize_message`
returns `get_serialized_size()` bytes, an upper bound: every empty sequence of 8-byte elements
(JointState velocity/effort, ParameterValue arrays) adds alignment that is never written, so the
payload ends in up to 8 bytes of uninitialized memory. Payloads received over DDS (what rosbag2
records) have the exact length, strict readers (rosbags) reject the longer ones, and the garbage
should not land in files. The CDR bytes still come from rclpy; the exact length comes from rosbags'
generated size function (`Typestore.get_msgdef(t).getsize_cdr`, duck-typed, so it reads the rclpy
message's fields directly) over the msg_defs/ type store.

Only types with a sequence of 8-byte primitives somewhere can be over-allocated; for all others
`needs_trim()` is False (cached per type) and nothing is computed per message.
"""
from __future__ import annotations

import functools
from typing import Any

from rosbags.interfaces import Nodetype

from tyre_node.bag import schema

_EIGHT_BYTE = {"int64", "uint64", "float64"}
_HEADER = 4  # CDR encapsulation; alignment counts from after it


@functools.lru_cache(maxsize=None)
def needs_trim(type_name: str) -> bool:
    """True if rmw may over-allocate this type (it has a sequence of 8-byte primitives)."""
    full = schema.normalize_type_name(type_name)
    for _, (node, desc) in schema.typestore(full).fielddefs[full][1]:
        if node == Nodetype.SEQUENCE and desc[0][0] == Nodetype.BASE and desc[0][1][0] in _EIGHT_BYTE:
            return True
    return any(needs_trim(dep) for dep in schema.direct_dependencies(full))


@functools.lru_cache(maxsize=None)
def _size_function(type_name: str) -> Any:
    """msg -> its exact CDR length, the 4-byte encapsulation header included."""
    full = schema.normalize_type_name(type_name)
    store = schema.typestore(full)
    getsize = store.get_msgdef(full).getsize_cdr
    return lambda msg: _HEADER + getsize(0, msg, store)


def trim(type_name: str, msg: Any, data: bytes) -> bytes:
    """data cut to the exact length when rmw over-allocated it (never lengthened)."""
    if not needs_trim(type_name):
        return data
    exact = _size_function(type_name)(msg)
    return data[:exact] if exact < len(data) else data

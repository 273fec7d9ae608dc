"""The hot-path messages as CDR bytes, without rclpy's per-message conversion: WrenchStamped and
JointState packed directly (`wrench_stamped_packer`, `joint_state_packer`: the node's outputs, the
simulator's and the load generator's states), JointState states read directly
(`decode_joint_state`, `screen_joint_state`, `joint_state_names`: the node's inputs;
anything not plain goes to rclpy), and WrenchStamped read directly (`decode_wrench_stamped`: the
references a bag replay pairs with the states; anything not plain goes to the bag reader's decoder).

No rclpy here: the offline replay (`tyre_node.fusion.dataset`) reads bags with these functions.

The node publishes and records each output as serialized bytes. Going through rclpy
(`serialize_message`) converts the Python message to a C struct and serializes it: tens of
microseconds per output. The WrenchStamped layout is fixed, so one `struct` pack per output gives
the same payload in about a microsecond. Layout (XCDR1, little endian; alignment counts from the
end of the 4-byte encapsulation header):

    00 01 00 00                   encapsulation: CDR_LE
    int32 sec, uint32 nanosec     header.stamp
    uint32 len, bytes[len]        header.frame_id, len includes the terminating NUL
    pad to 8                      (padding bytes are zero here; rclpy leaves them undefined)
    float64 x 6                   wrench.force.{x,y,z}, wrench.torque.{x,y,z}

`test/test_node_cdr.py` holds it equal to rclpy's deserialization of these bytes and to
`serialize_message` on every byte that serializer defines.
"""
from __future__ import annotations

import struct
from typing import Callable, Sequence

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"


def wrench_stamped_packer(frame_id: str) -> Callable[[int, int, Sequence[float]], bytes]:
    """A function (sec, nanosec, (Fx, Fy, Fz, Mx, My, Mz)) -> CDR bytes for this frame_id."""
    frame = frame_id.encode("utf-8")
    if b"\x00" in frame:
        raise ValueError(f"frame_id {frame_id!r} contains a NUL character")
    string_end = 12 + len(frame) + 1            # stamp (8) + length (4) + chars + NUL
    pad = -string_end % 8
    layout = struct.Struct(f"<4siII{len(frame) + 1}s{pad}x6d")
    pack = layout.pack
    length = len(frame) + 1

    def pack_wrench(sec: int, nanosec: int, values: Sequence[float]) -> bytes:
        fx, fy, fz, mx, my, mz = values
        return pack(ENCAPSULATION_CDR_LE, sec, nanosec, length, frame, fx, fy, fz, mx, my, mz)

    return pack_wrench


def joint_state_packer(names: Sequence[str], frame_id: str = "") -> Callable[[int, int, Sequence[float]], bytes]:
    """A function (sec, nanosec, positions) -> CDR bytes of a JointState with these channel names
    and frame_id, and no velocity or effort (the state a simulator or load generator sends).
    `positions` must have one value per name. Layout as `decode_joint_state` reads it."""
    encoded = [n.encode("utf-8") for n in names]
    frame = frame_id.encode("utf-8")
    if any(b"\x00" in n for n in [frame, *encoded]):
        raise ValueError(f"a channel name or the frame_id contains a NUL character: {list(names)}, {frame_id!r}")
    parts = [b"", struct.pack("<I", len(frame) + 1) + frame + b"\x00"]   # the stamp is packed per call
    size = 4 + 8 + 4 + len(frame) + 1

    def align(n: int) -> None:
        nonlocal size
        pad = -(size - 4) % n
        parts.append(b"\x00" * pad)
        size += pad

    align(4)
    parts.append(struct.pack("<I", len(encoded)))
    size += 4
    for name in encoded:
        align(4)
        parts.append(struct.pack("<I", len(name) + 1) + name + b"\x00")
        size += 4 + len(name) + 1
    align(4)
    parts.append(struct.pack("<I", len(encoded)))
    size += 4
    if encoded:
        align(8)
    middle = b"".join(parts)
    values = struct.Struct(f"<{len(encoded)}d")
    stamp = struct.Struct("<4siI")
    tail = struct.pack("<II", 0, 0)                      # velocity, effort: empty

    def pack_state(sec: int, nanosec: int, positions: Sequence[float]) -> bytes:
        return stamp.pack(ENCAPSULATION_CDR_LE, sec, nanosec) + middle + values.pack(*positions) + tail

    return pack_state


# --------------------------------------------------------------------------- JointState in
# sensor_msgs/JointState (XCDR1, little endian; alignment counts from the end of the header):
#     int32 sec, uint32 nanosec, string frame_id       header
#     uint32 n, string[n]                              name (each: uint32 len incl. NUL, bytes)
#     uint32 n, pad to 8, float64[n]                   position, then velocity, then effort
# A string is "plain" when it is ASCII with exactly one NUL, at its end. For a message whose
# strings are all plain and whose sequences all fit, rclpy's reading is plain too, so the fast path
# returns exactly what `deserialize_message` would. Anything else (another encapsulation, a
# non-ASCII or odd string, a count running past the end) is left to rclpy, which is the one judge
# of what is a JointState: `decode_joint_state` returns None for those.
_U32 = struct.Struct("<I")
_U32_BE = struct.Struct(">I")
_STAMP = struct.Struct("<iI")  # header.stamp: sec, nanosec
_DOUBLES: dict[int, struct.Struct] = {}    # count -> its struct, made once per count seen


def _doubles(count: int) -> struct.Struct:
    layout = _DOUBLES.get(count)
    if layout is None:
        layout = struct.Struct(f"<{count}d")
        if len(_DOUBLES) < 64:
            _DOUBLES[count] = layout
    return layout


def _raw_string_at(data: bytes, off: int, end: int, u32: struct.Struct) -> tuple[bytes, int] | None:
    """(the bytes before the terminating NUL, offset after it) of the CDR string at `off`
    (aligned), else None. An embedded NUL stays part of the bytes."""
    off += -(off - 4) % 4
    if off + 4 > end:
        return None
    (length,) = u32.unpack_from(data, off)
    off += 4
    stop = off + length
    if length == 0 or stop > end or data[stop - 1] != 0:
        return None
    return data[off:stop - 1], stop


def _string_at(data: bytes, off: int, end: int) -> tuple[str, int] | None:
    """(text, offset after it) of the plain CDR string at `off` (aligned), else None."""
    item = _raw_string_at(data, off, end, _U32)
    if item is None:
        return None
    raw, stop = item
    if not raw.isascii() or b"\x00" in raw:
        return None
    return raw.decode("ascii"), stop


def screen_joint_state(data: bytes, max_bytes: int, max_channels: int) -> tuple[str, str] | None:
    """(drop reason, detail) when JointState bytes are too big to be a state, judged without
    decoding them: their size, then the count of `name` (read from its place after the
    frame_id). None when they pass (or the count cannot be read: the decoder judges those)."""
    size = len(data)
    if size > max_bytes:
        return "oversized_state", f"{size} bytes > {max_bytes}"
    if size < 20 or data[0] != 0:
        return None
    u32 = _U32 if data[1] & 1 else _U32_BE
    (frame_length,) = u32.unpack_from(data, 12)
    off = 16 + frame_length
    off += -(off - 4) % 4
    if off + 4 > size:
        return None
    (count,) = u32.unpack_from(data, off)
    if count > max_channels:
        return "too_many_channels", f"{count} channels > {max_channels}"
    return None


def _name_sequence(data: bytes, end: int, u32: struct.Struct,
                   read: Callable[[bytes, int, int], tuple[str, int] | None]) -> tuple[tuple[str, ...], int] | None:
    """(names, offset after them) of a JointState's header.frame_id and `name` sequence from byte 12,
    every string read by `read(data, offset, end)`; None if they are not readable."""
    item = read(data, 12, end)                     # header.frame_id (not used, but must be readable)
    if item is None:
        return None
    off = item[1] + -(item[1] - 4) % 4
    if off + 4 > end:
        return None
    (count,) = u32.unpack_from(data, off)
    off += 4
    if 5 * count > end - off:                      # a string is >= 5 bytes: bound before looping
        return None
    names = []
    for _ in range(count):
        item = read(data, off, end)
        if item is None:
            return None
        names.append(item[0])
        off = item[1]
    return tuple(names), off


def joint_state_names(data: bytes) -> tuple[str, ...] | None:
    """The `name` strings of JointState CDR bytes (little or big endian) exactly as received, or
    None if they cannot be read. rclpy ends a string at its first NUL, so `slip_ratio\\0junk`
    would read as `slip_ratio`; here every byte up to the terminating NUL is part of the name
    (decoded as UTF-8, other bytes kept as surrogate escapes), so it matches no channel."""
    end = len(data)
    if end < 16 or data[0] != 0:
        return None
    u32 = _U32 if data[1] & 1 else _U32_BE

    def read(data: bytes, off: int, end: int) -> tuple[str, int] | None:
        item = _raw_string_at(data, off, end, u32)
        return None if item is None else (item[0].decode("utf-8", "surrogateescape"), item[1])
    found = _name_sequence(data, end, u32, read)
    return None if found is None else found[0]


# (bytes 12.. up to the end of `name`, names) of recently decoded messages: a sender's frame_id and
# channel names are the same in every message, so their bytes are compared instead of decoded again
_NAME_PREFIXES: list[tuple[bytes, tuple[str, ...]]] = []
_NAME_PREFIXES_MAX = 16


def _names(data: bytes, end: int) -> tuple[tuple[str, ...], int] | None:
    """(names, offset after `name`) of a plain frame_id + name sequence at byte 12, else None."""
    for prefix, names in _NAME_PREFIXES:
        if data.startswith(prefix, 12):
            return names, 12 + len(prefix)
    found = _name_sequence(data, end, _U32, _string_at)
    if found is None:
        return None
    if len(_NAME_PREFIXES) >= _NAME_PREFIXES_MAX:  # e.g. a fuzzer's every message is new
        _NAME_PREFIXES.pop(0)
    _NAME_PREFIXES.append((data[12:found[1]], found[0]))
    return found


def decode_joint_state(data: bytes) -> tuple[int, int, tuple[str, ...], tuple[float, ...]] | None:
    """(sec, nanosec, names, positions) of a plain CDR JointState, or None: then ask rclpy.

    Offsets are absolute; CDR alignment is relative to byte 4, hence the `(off - 4)`."""
    end = len(data)
    if end < 24 or data[:4] != ENCAPSULATION_CDR_LE:
        return None
    sec, nanosec = _STAMP.unpack_from(data, 4)
    item = _names(data, end)
    if item is None:
        return None
    names, off = item
    sequences = []
    for _ in range(3):                             # position, velocity, effort must all fit
        off += -(off - 4) % 4
        if off + 4 > end:
            return None
        (count,) = _U32.unpack_from(data, off)
        off += 4
        if count:
            off += -(off - 4) % 8
            if off + 8 * count > end:
                return None
            sequences.append(_doubles(count).unpack_from(data, off))
            off += 8 * count
        else:
            sequences.append(())
    return sec, nanosec, names, sequences[0]


# --------------------------------------------------------------------------- WrenchStamped in
_WRENCH = struct.Struct("<6d")


def decode_wrench_stamped(data: bytes) -> tuple[int, int, tuple[float, ...]] | None:
    """(sec, nanosec, (Fx, Fy, Fz, Mx, My, Mz)) of a plain CDR WrenchStamped (the layout in the
    module docstring, a plain frame_id), or None: then ask a full decoder.

    Why not a library's decoder: a replay reads a million of these. Measured on the same 120 k
    references of a bench bag in one run (bench/bench_fit.py, load average 5.6 on 2 cores):
    mcap_ros2's decoder 21 us, rosbags' `deserialize_cdr` 8.5 us, this 2.4 us per message."""
    end = len(data)
    if end < 20 or data[:4] != ENCAPSULATION_CDR_LE:
        return None
    sec, nanosec = _STAMP.unpack_from(data, 4)
    item = _string_at(data, 12, end)               # header.frame_id
    if item is None:
        return None
    off = item[1] + -(item[1] - 4) % 8
    if off + 48 > end:
        return None
    return sec, nanosec, _WRENCH.unpack_from(data, off)

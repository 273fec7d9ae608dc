"""The node's direct WrenchStamped CDR packing (tyre_node/cdr.py) against rclpy's own
typesupport: the bytes deserialize to exactly the values packed, and equal `serialize_message`'s
output on every byte that serializer defines (it leaves the alignment padding undefined). The
direct JointState and WrenchStamped readers either defer (None) or read exactly what rclpy reads,
and for WrenchStamped also what the bag reader's full decoder (mcap_ros2) reads."""
from __future__ import annotations

import math
import struct

import pytest
from geometry_msgs.msg import WrenchStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from tyre_node.cdr import decode_joint_state, decode_wrench_stamped, wrench_stamped_packer
from tyre_node.ros.node import read_joint_state

VALUES = [(1.5, -2.25, 4000.0, 0.0, -0.0, 1e-300),
          (math.pi, -math.e, 1e308, -1e308, 5e-324, 123456.789)]


def _reference(frame: str, sec: int, nanosec: int, values) -> WrenchStamped:
    m = WrenchStamped()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    f, t = m.wrench.force, m.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = values
    return m


@pytest.mark.parametrize("frame", ["", "w", "wheel_fl", "wheel_rear_left", "x" * 7, "x" * 8, "ünï"])
@pytest.mark.parametrize("values", VALUES)
def test_packed_bytes_are_what_rclpy_reads_and_writes(frame, values):
    sec, nanosec = -2_000_000_000, 999_999_999
    data = wrench_stamped_packer(frame)(sec, nanosec, values)
    msg = deserialize_message(data, WrenchStamped)
    assert msg.header.frame_id == frame
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
    f, t = msg.wrench.force, msg.wrench.torque
    got = (f.x, f.y, f.z, t.x, t.y, t.z)
    assert [x.hex() for x in got] == [x.hex() for x in values]  # bit-exact (signed zeros too)
    ref = serialize_message(_reference(frame, sec, nanosec, values))
    assert len(ref) == len(data)
    string_end = 4 + 12 + len(frame.encode()) + 1
    pad = -(string_end - 4) % 8
    defined = [i for i in range(len(data)) if not string_end <= i < string_end + pad]
    assert bytes(data[i] for i in defined) == bytes(ref[i] for i in defined)
    assert data[string_end:string_end + pad] == b"\0" * pad


def test_nul_in_frame_id_is_refused():
    with pytest.raises(ValueError):
        wrench_stamped_packer("a\0b")


# ----------------------------------------------------------------------------- JointState in
ASCII_NAME = st.text(st.characters(min_codepoint=1, max_codepoint=127), max_size=24)
ANY_NAME = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\0"), max_size=12)
DOUBLES = st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), max_size=9)


def _joint_state(sec, nanosec, frame, names, position, velocity, effort) -> bytes:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    m.header.frame_id = frame
    m.name, m.position, m.velocity, m.effort = names, position, velocity, effort
    return serialize_message(m)


def _bits(values) -> list[str]:
    return [float(v).hex() if v == v else repr(struct.pack("<d", v)) for v in values]


MESSAGES = st.builds(_joint_state, st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1),
                     st.one_of(ASCII_NAME, ANY_NAME), st.lists(st.one_of(ASCII_NAME, ANY_NAME), max_size=10),
                     DOUBLES, DOUBLES, DOUBLES)


def _agrees_with_rclpy(data: bytes) -> None:
    """The direct decoder either defers (None) or returns exactly what rclpy reads."""
    fast = decode_joint_state(data)
    if fast is None:
        return
    msg = deserialize_message(data, JointState)  # must not raise: fast accepted it
    assert fast[:2] == (msg.header.stamp.sec, msg.header.stamp.nanosec)
    assert list(fast[2]) == list(msg.name)
    assert _bits(fast[3]) == _bits(msg.position)



@settings(max_examples=400, deadline=None)
@given(MESSAGES)
def test_direct_decoder_reads_what_rclpy_reads(data):
    _agrees_with_rclpy(data)


@settings(max_examples=200, deadline=None)
@given(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1), ASCII_NAME, st.lists(ASCII_NAME, max_size=10),
       DOUBLES, DOUBLES, DOUBLES)
def test_plain_messages_take_the_direct_path(sec, nanosec, frame, names, position, velocity, effort):
    data = _joint_state(sec, nanosec, frame, names, position, velocity, effort)
    assert decode_joint_state(data) is not None
    assert read_joint_state(data)[2] == tuple(names)


@settings(max_examples=1000, deadline=None)
@given(MESSAGES, st.data())
def test_mutated_bytes_never_make_the_decoders_disagree(data, draw):
    """Flip, cut or extend the bytes: the direct decoder defers or agrees, never invents."""
    buf = bytearray(data)
    for _ in range(draw.draw(st.integers(1, 4))):
        kind = draw.draw(st.sampled_from(["flip", "cut", "extend", "count"]))
        if kind == "flip" and buf:
            i = draw.draw(st.integers(0, len(buf) - 1))
            buf[i] = draw.draw(st.integers(0, 255))
        elif kind == "cut":
            del buf[draw.draw(st.integers(0, len(buf))):]
        elif kind == "extend":
            buf += draw.draw(st.binary(max_size=16))
        elif kind == "count" and len(buf) >= 24:  # a length or count word set to something odd
            i = draw.draw(st.integers(12, len(buf) - 4)) & ~3
            buf[i:i + 4] = struct.pack("<I", draw.draw(st.sampled_from([0, 1, 2, 7, 2**31, 2**32 - 1])))
    _agrees_with_rclpy(bytes(buf))


def test_garbage_is_refused_by_both_paths():
    for data in (b"", b"\x00", b"\x00\x01\x00\x00", b"\xff" * 64, b"\x00\x01\x00\x00" + b"\xff" * 60):
        assert decode_joint_state(data) is None
        with pytest.raises(RuntimeError):  # rclpy's RMWError
            read_joint_state(data)


@pytest.mark.parametrize("value", [0x00, 0x01, 0x41, 0x7f, 0x80, 0xff])
def test_every_single_byte_change_keeps_the_decoders_agreeing(value):
    """Exhaustive over the bytes of a typical state (lengths, NUL terminators, counts, padding)."""
    data = _joint_state(12, 345, "wheel_fl", ["slip_ratio", "slip_angle", "vertical_load", "longitudinal_speed"],
                        [0.03, 0.02, 4000.0, 16.7], [1.0], [])
    for i in range(len(data)):
        buf = bytearray(data)
        buf[i] = value
        _agrees_with_rclpy(bytes(buf))


@settings(max_examples=150, deadline=None)
@given(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1), st.lists(ANY_NAME, max_size=10), ANY_NAME,
       st.data())
def test_packed_states_are_what_rclpy_reads(sec, nanosec, names, frame, draw):
    from tyre_node.cdr import joint_state_packer

    positions = draw.draw(st.lists(st.floats(width=64), min_size=len(names), max_size=len(names)))
    data = joint_state_packer(names, frame)(sec, nanosec, positions)
    msg = deserialize_message(data, JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (sec, nanosec, frame)
    assert list(msg.name) == names and _bits(msg.position) == _bits(positions)
    assert list(msg.velocity) == [] and list(msg.effort) == []
    fields = read_joint_state(data)
    assert (*fields[:2], tuple(fields[2])) == (sec, nanosec, tuple(names)) and _bits(fields[3]) == _bits(positions)


# ------------------------------------------------------------------ names compared as raw bytes
def _pack_names(raw_names: list[bytes], order: str = "<", frame: bytes = b"wheel_fl") -> bytes:
    """A JointState in XCDR1 with these exact name bytes (NULs inside kept), positions 0.0 ... ."""
    u32 = struct.Struct(order + "I")
    out = bytearray(b"\x00\x01\x00\x00" if order == "<" else b"\x00\x00\x00\x00")
    out += struct.pack(order + "iI", 7, 8)

    def align(n: int) -> None:
        out.extend(b"\x00" * (-(len(out) - 4) % n))

    for item in [frame, None, *raw_names]:
        align(4)
        if item is None:
            out += u32.pack(len(raw_names))
        else:
            out += u32.pack(len(item) + 1) + item + b"\x00"
    align(4)
    out += u32.pack(len(raw_names))
    align(8)
    out += struct.pack(f"{order}{len(raw_names)}d", *[float(i) for i in range(len(raw_names))])
    return bytes(out + u32.pack(0) + u32.pack(0))


REQUIRED = [b"slip_ratio", b"slip_angle", b"vertical_load"]


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("which", range(3))
@pytest.mark.parametrize("junk", [b"\x00", b"\x00junk", b"\x00\x00", b"\x00\xff\xfe", b"\x00slip_ratio"])
def test_an_embedded_nul_is_part_of_the_name(order, which, junk):
    """Issue 14 defect 7: `slip_ratio\\0junk` was read as `slip_ratio` (rclpy ends a string at
    its first NUL). The node sees the raw bytes: the name matches no channel, the state is dropped
    as missing a required channel."""
    from tyre_node.physics.state import ChannelDefaults, InputLimits, parse_state

    names = list(REQUIRED)
    names[which] += junk
    data = _pack_names(names, order)
    assert list(deserialize_message(data, JointState).name)[which] == REQUIRED[which].decode()  # rclpy's reading
    sec, nanosec, read, positions = read_joint_state(data)
    assert (sec, nanosec) == (7, 8)
    assert read[which].encode("utf-8", "surrogateescape") == names[which]
    parsed = parse_state(read, positions, ChannelDefaults(), InputLimits())
    assert parsed.values is None and parsed.reason == "missing_channel", parsed


@pytest.mark.parametrize("order", ["<", ">"])
def test_plain_names_read_the_same_in_both_byte_orders(order):
    data = _pack_names(REQUIRED + [b"pressure"], order)
    fields = read_joint_state(data)
    assert fields[2] == ("slip_ratio", "slip_angle", "vertical_load", "pressure")
    assert list(fields[3]) == [0.0, 1.0, 2.0, 3.0] == list(deserialize_message(data, JointState).position)


# -------------------------------------------------------------------------- WrenchStamped in
def _bag_decoder():
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    from tyre_node.bag.schema import message_definition

    name = "geometry_msgs/msg/WrenchStamped"
    schema = Schema(id=1, name=name, encoding="ros2msg", data=message_definition(name).encode())
    return DecoderFactory().decoder_for("cdr", schema)


BAG_DECODER = _bag_decoder()
WRENCHES = st.builds(lambda frame, sec, nanosec, values: serialize_message(_reference(frame, sec, nanosec, values)),
                     st.one_of(ASCII_NAME, ANY_NAME), st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1),
                     st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=64)] * 6))


def _wrench_agrees(data: bytes) -> None:
    """The direct reader defers (None) or returns what rclpy and mcap_ros2 read, bit for bit."""
    fast = decode_wrench_stamped(data)
    if fast is None:
        return
    for msg in (deserialize_message(data, WrenchStamped), BAG_DECODER(data)):  # neither may raise
        f, t = msg.wrench.force, msg.wrench.torque
        assert fast[:2] == (msg.header.stamp.sec, msg.header.stamp.nanosec)
        assert _bits(fast[2]) == _bits((f.x, f.y, f.z, t.x, t.y, t.z))


@pytest.mark.parametrize("frame", ["", "w", "wheel_fl", "x" * 7, "x" * 8])
@pytest.mark.parametrize("values", VALUES)
def test_plain_wrenches_take_the_direct_path(frame, values):
    for data in (serialize_message(_reference(frame, 7, 8, values)), wrench_stamped_packer(frame)(7, 8, values)):
        assert decode_wrench_stamped(data) == (7, 8, values)
        _wrench_agrees(data)


@settings(max_examples=600, deadline=None)
@given(WRENCHES, st.data())
def test_mutated_wrenches_never_make_the_readers_disagree(data, draw):
    buf = bytearray(data)
    for _ in range(draw.draw(st.integers(0, 3))):
        kind = draw.draw(st.sampled_from(["flip", "cut", "extend"]))
        if kind == "flip" and buf:
            buf[draw.draw(st.integers(0, len(buf) - 1))] = draw.draw(st.integers(0, 255))
        elif kind == "cut":
            del buf[draw.draw(st.integers(0, len(buf))):]
        elif kind == "extend":
            buf += draw.draw(st.binary(max_size=16))
    _wrench_agrees(bytes(buf))


def test_wrench_garbage_and_other_encodings_are_deferred():
    plain = serialize_message(_reference("wheel_fl", 1, 2, VALUES[0]))
    big_endian = b"\x00\x00\x00\x00" + plain[4:]
    for data in (b"", b"\x00\x01\x00\x00", b"\xff" * 80, plain[:-1], big_endian,
                 serialize_message(_reference("ü", 1, 2, VALUES[0]))):
        assert decode_wrench_stamped(data) is None

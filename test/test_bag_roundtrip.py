"""Recorder -> file -> readers: our reader, mcap_ros2 and rosbags agree on counts and values."""
from __future__ import annotations

import collections
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterValue
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tyre_node.bag import schema
from tyre_node.bag.reader import BagReader
from tyre_node.bag.recorder import Recorder, RecorderConfig, serialize_exact

from _paths import BAGS

NS = "/vehicle"
WHEELS = ("fl", "fr", "rl", "rr")
T0 = 1_700_000_000_000_000_000
PROVENANCE = {"package_version": "0.1.0", "tir_name": "tyre.tir", "tir_sha256": "ab" * 32,
              "checkpoint_sha256": "cd" * 32, "parameters": "fused_method: learned\nwheels: [fl, fr]\n"}
TIR = b"[MDI_HEADER]\nFILE_TYPE = 'tir'\n[MODEL]\nFITTYP = 61\n"


def state(i: int, wheel_index: int) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + i * 1_000_000, 1_000_000_000)
    msg.header.frame_id = WHEELS[wheel_index]
    msg.name = ["slip_ratio", "slip_angle", "vertical_load", "inclination_angle", "longitudinal_speed"]
    msg.position = [0.001 * i, -0.0005 * i, 4000.0 + wheel_index, 0.01, 20.0]
    return msg


def wrench(i: int, wheel_index: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + i * 1_000_000, 1_000_000_000)
    msg.header.frame_id = WHEELS[wheel_index]
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = 10.0 * i, -3.5 * i, 4000.0
    msg.wrench.torque.z = 0.25 * i
    return msg


def diagnostics(i: int) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name=f"tyre_node: {w}", message="ok",
                                   hardware_id=w, values=[KeyValue(key="rate_hz", value=str(1000 + i))])
                  for w in WHEELS]
    return msg


def parameter_event(i: int) -> ParameterEvent:
    return ParameterEvent(node="/vehicle/tyre_node", new_parameters=[
        Parameter(name="fused_method", value=ParameterValue(type=4, string_value="learned")),
        Parameter(name="gain", value=ParameterValue(type=3, double_value=0.5 * i)),
        Parameter(name="wheels", value=ParameterValue(type=9, string_array_value=list(WHEELS)))])


def record(directory: Path, n: int = 200, **cfg) -> tuple[Path, dict[str, list]]:
    """Record n ticks of 4 wheels (state + pacejka), diagnostics, parameter events, clock."""
    rec = Recorder(RecorderConfig(directory, **cfg), PROVENANCE, {"tyre.tir": TIR})
    for w in WHEELS:
        rec.add_topic(f"{NS}/wheels/{w}/state", "sensor_msgs/msg/JointState")
    rec.start()
    sent: dict[str, list] = collections.defaultdict(list)

    def put(topic, msg, t):
        assert rec.write(topic, msg, t)
        sent[topic].append(msg)

    for i in range(n):
        t = T0 + i * 1_000_000
        for k, w in enumerate(WHEELS):
            put(f"{NS}/wheels/{w}/state", state(i, k), t + k)
            # auto-declared from the message class on first write
            put(f"{NS}/wheels/{w}/force/pacejka", wrench(i, k), t + 10 + k)
        if i % 50 == 0:
            put("/diagnostics", diagnostics(i), t + 20)
            put("/parameter_events", parameter_event(i), t + 21)
            put("/clock", Clock(), t + 22)
    status = rec.close()
    assert status.state == "stopped" and status.error is None, status
    assert status.dropped == 0 and status.messages == sum(map(len, sent.values()))
    return Path(status.path), sent


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return record(tmp_path_factory.mktemp("rec"))


def test_layout_provenance_and_attachments(recording):
    folder, _ = recording
    assert sorted(p.name for p in folder.iterdir()) == ["metadata.yaml", "tyre_node_0.mcap"]
    reader = BagReader(folder)
    assert reader.closed_cleanly
    assert reader.provenance == PROVENANCE
    assert reader.attachments == {"tyre.tir": TIR}
    with open(folder / "tyre_node_0.mcap", "rb") as f:
        mcap = make_reader(f)
        assert mcap.get_header().profile == "ros2"
        summary = mcap.get_summary()
        for channel in summary.channels.values():
            sch = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "cdr" and sch.encoding == "ros2msg"
            assert sch.data.decode() == schema.message_definition(sch.name)
            assert channel.metadata["topic_type_hash"] == schema.type_hash(sch.name)
            qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert qos[0]["reliability"] == 1 and qos[0]["durability"] == 2  # v8: reliable, volatile
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        # a complete serialized_metadata record or none: we write none
        assert "rosbag2" not in {m.name for m in mcap.iter_metadata()}


def test_our_reader_returns_every_message_in_time_order_with_values(recording):
    folder, sent = recording
    reader = BagReader(folder)
    got: dict[str, list] = collections.defaultdict(list)
    last = -1
    for m in reader.messages():
        assert m.log_time_ns >= last
        last = m.log_time_ns
        got[m.topic].append(m.msg)
    assert {t: len(v) for t, v in got.items()} == {t: len(v) for t, v in sent.items()}
    for topic, msgs in sent.items():
        for original, decoded in zip(msgs, got[topic], strict=True):
            assert _compare_rclpy(original, decoded)
    assert {t: s.count for t, s in reader.topics.items()} == {t: len(v) for t, v in sent.items()}
    assert reader.topics[f"{NS}/wheels/fl/state"].type_name == "sensor_msgs/msg/JointState"


def _compare_rclpy(original, decoded) -> bool:
    """Field-by-field equality of an rclpy message and an object decoded by another library."""
    for name in original.get_fields_and_field_types():
        a, b = getattr(original, name), getattr(decoded, name)
        if hasattr(a, "get_fields_and_field_types"):
            assert _compare_rclpy(a, b), name
        elif isinstance(a, (list, tuple)) or hasattr(a, "tolist"):
            a = a.tolist() if hasattr(a, "tolist") else list(a)
            assert len(a) == len(b), name
            for x, y in zip(a, b, strict=True):
                assert _compare_rclpy(x, y) if hasattr(x, "get_fields_and_field_types") else x == y, name
        else:
            if isinstance(a, bytes) and len(a) == 1:  # rclpy: byte as bytes; others: as int
                a = a[0]
            assert a == b, (name, a, b)
    return True


def test_mcap_ros2_reads_identical_counts_and_values(recording):
    folder, sent = recording
    got = collections.defaultdict(list)
    with open(folder / "tyre_node_0.mcap", "rb") as f:
        for _, channel, _, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            got[channel.topic].append(decoded)
    assert {t: len(v) for t, v in got.items()} == {t: len(v) for t, v in sent.items()}
    for topic, msgs in sent.items():
        for original, decoded in zip(msgs, got[topic], strict=True):
            assert _compare_rclpy(original, decoded)


def test_rosbags_anyreader_with_jazzy_typestore_reads_identical_counts_and_values(recording):
    folder, sent = recording
    got = collections.defaultdict(list)
    with AnyReader([folder], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {t: len(v) for t, v in sent.items()}
        for connection in reader.connections:
            assert connection.digest == schema.type_hash(connection.msgtype)
        for connection, _, raw in reader.messages():
            got[connection.topic].append(reader.deserialize(raw, connection.msgtype))
    for topic, msgs in sent.items():
        assert len(got[topic]) == len(msgs)
        for original, decoded in zip(msgs, got[topic], strict=True):
            assert _compare_rclpy(original, decoded)


def test_metadata_yaml_is_rosbag2_version_9(recording):
    folder, sent = recording
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["tyre_node_0.mcap"]
    assert info["message_count"] == sum(map(len, sent.values()))
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {t: len(v) for t, v in sent.items()}
    qos = info["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"]
    assert qos[0]["reliability"] == "reliable" and qos[0]["history"] == "keep_last"
    assert info["files"][0]["message_count"] == info["message_count"]
    assert info["custom_data"] == PROVENANCE
    start = info["starting_time"]["nanoseconds_since_epoch"]
    assert start == T0 and info["duration"]["nanoseconds"] == BagReader(folder).duration_ns


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions_and_serialized_bytes(tmp_path, compression):
    rec = Recorder(RecorderConfig(tmp_path, compression=compression), PROVENANCE)
    rec.add_topic("/w", "geometry_msgs/msg/WrenchStamped")
    rec.start()
    for i in range(100):
        assert rec.write("/w", serialize_exact(wrench(i, 0)), T0 + i)
    folder = Path(rec.close().path)
    with open(folder / "tyre_node_0.mcap", "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    assert indexes and all(ci.compression == ("" if compression == "none" else compression) for ci in indexes)
    values = [m.msg.wrench.force.x for m in BagReader(folder).messages()]
    assert values == [10.0 * i for i in range(100)]


def test_rotation_by_size_keeps_every_message_across_files(tmp_path):
    folder, sent = record(tmp_path, n=1500, max_bytes=64 * 1024)
    files = sorted(folder.glob("*.mcap"))
    assert len(files) >= 3
    reader = BagReader(folder)
    assert reader.closed_cleanly and all(r.closed_cleanly for r in reader.reports)
    assert reader.message_count == sum(map(len, sent.values()))
    assert all(r.metadata["tyre_node"] == PROVENANCE and r.attachments == {"tyre.tir": TIR}
               for r in reader.reports)  # provenance in every file
    for report in reader.reports[:-1]:
        # rotation happens at the first flush past max_bytes: overshoot below one chunk + summary
        assert report.path.stat().st_size < 64 * 1024 + 2 * 64 * 1024 // 8 + 16 * 1024
    stamps = [m.log_time_ns for m in reader.messages(topics=[f"{NS}/wheels/fl/state"])]
    assert stamps == sorted(stamps) and len(stamps) == 1500
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == [f"tyre_node_{i}.mcap" for i in range(len(files))]
    with AnyReader([folder], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as any_reader:
        assert sum(1 for _ in any_reader.messages()) == reader.message_count


def test_unordered_read_sorted_by_log_time_is_the_ordered_read(tmp_path):
    """messages(ordered=False) (file order, what the replay reads) stable-sorted by log time is
    messages(), ties and all, across rotated files and for messages logged out of time order;
    decode() of an undecoded message is the eager decode."""
    rec = Recorder(RecorderConfig(tmp_path, max_bytes=16 * 1024), PROVENANCE)
    rec.start()
    for i in range(600):
        t = T0 + (i ^ 5) * 1_000_000  # every block of 8 written out of log-time order
        assert rec.write(f"{NS}/wheels/fl/state", state(i, 0), t)
        assert rec.write(f"{NS}/wheels/fl/force/reference", wrench(i, 0), t)  # a tie with the state
    folder = Path(rec.close().path)
    reader = BagReader(folder)
    assert len(reader.files) >= 2
    ordered = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
    unordered = list(reader.messages(decode=False, ordered=False))
    assert [(m.topic, m.log_time_ns, m.data) for m in unordered] != ordered  # really not in order
    assert sorted(((m.topic, m.log_time_ns, m.data) for m in unordered), key=lambda item: item[1]) == ordered
    eager = list(reader.messages(ordered=False))
    assert all(m.msg is None for m in unordered)
    assert [reader.decode(m) for m in unordered[:50]] == [m.msg for m in eager[:50]]


def test_rotation_by_duration(tmp_path):
    rec = Recorder(RecorderConfig(tmp_path, max_duration_s=0.1), PROVENANCE)
    rec.start()
    for i in range(1000):  # 1 s of log time at 1 kHz
        rec.write("/vehicle/wheels/fl/force/pacejka", wrench(i, 0), T0 + i * 1_000_000)
    folder = Path(rec.close().path)
    reader = BagReader(folder)
    assert len(reader.files) == 10
    for report in reader.reports:
        assert report.messages == 100 and report.end_ns - report.start_ns < 100_000_000
    assert reader.message_count == 1000


def test_wrong_type_and_undeclared_bytes_are_dropped_not_written(tmp_path):
    rec = Recorder(RecorderConfig(tmp_path), PROVENANCE)
    rec.add_topic("/s", "sensor_msgs/msg/JointState")
    rec.start()
    assert rec.write("/s", wrench(0, 0), T0)          # accepted into the queue ...
    assert rec.write("/undeclared", b"\x00\x01\x00\x00", T0 + 1)
    assert rec.write("/s", state(1, 0), T0 + 2)
    status = rec.close()
    assert status.messages == 1 and status.dropped == 2  # ... but dropped by the writer, with reasons
    assert any("records sensor_msgs/msg/JointState" in w for w in rec.warnings())
    assert [m.topic for m in BagReader(status.path).messages()] == ["/s"]


def test_reader_needs_no_rclpy():
    import subprocess
    import sys
    code = ("import sys; from tyre_node.bag.reader import BagReader; "
            f"r = BagReader({str(BAGS / 'talker')!r}); n = sum(1 for _ in r.messages()); "
            "assert n == 20 and 'rclpy' not in sys.modules, sorted(m for m in sys.modules if 'rcl' in m)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr

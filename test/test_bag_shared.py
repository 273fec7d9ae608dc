"""Our reader on real rosbag2 bags (test/data/bags): counts and values equal rosbags' reading."""
from __future__ import annotations

import collections
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from tyre_node.bag.reader import BagReader

from _paths import BAGS


def _plain(value):
    """Decoded values of either library as plain Python for comparison."""
    if isinstance(value, (bytes, bytearray)):  # mcap_ros2: uint8/byte arrays as bytes
        return list(value)
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "__dataclass_fields__"):  # rosbags: constants and the empty-struct member are fields
        return {k: _field(k, getattr(value, k)) for k in value.__dataclass_fields__
                if k != "__msgtype__" and not k.isupper() and k != "structure_needs_at_least_one_member"}
    if hasattr(value, "__slots__"):  # mcap_ros2 dynamic classes
        return {k: _field(k, getattr(value, k)) for k in value.__slots__}
    return value


def _field(name: str, value):
    plain = _plain(value)
    if "byte" in name:  # ROS byte: rosbags decodes int8, mcap_ros2 uint8
        return [v & 0xFF for v in plain] if isinstance(plain, list) else plain & 0xFF
    return plain


def _rosbags_messages(paths: list[Path]):
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader(paths, default_typestore=store) as reader:
        return [(c.topic, t, _plain(reader.deserialize(raw, c.msgtype))) for c, t, raw in reader.messages()]


@pytest.mark.parametrize("name, files, messages, clean", [
    ("talker", 1, 20, True), ("cdr_test", 1, 7, True), ("wbag", 5, 6074, True),
    ("multiple_files", 3, 3177, False)])  # no metadata.yaml: what a crashed rosbag2 leaves
def test_reads_rosbag2_bag(name, files, messages, clean):
    reader = BagReader(BAGS / name)
    assert len(reader.files) == files
    assert reader.message_count == messages
    assert all(r.closed_cleanly for r in reader.reports)
    assert reader.closed_cleanly is clean
    got = list(reader.messages())
    assert len(got) == messages and reader.decode_errors == 0
    assert all(a.log_time_ns <= b.log_time_ns for a, b in pairwise(got))
    assert collections.Counter(m.topic for m in got) == {t: s.count for t, s in reader.topics.items() if s.count}


@pytest.mark.parametrize("name", ["talker", "cdr_test", "wbag"])
def test_counts_equal_metadata_yaml(name):
    info = yaml.safe_load((BAGS / name / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    reader = BagReader(BAGS / name)
    assert reader.message_count == info["message_count"]
    expected = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert {t: s.count for t, s in reader.topics.items()} == expected
    types = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"] for t in info["topics_with_message_count"]}
    assert {t: s.type_name for t, s in reader.topics.items()} == types


def _mcap_ros2_messages(path: Path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(c.topic, m.log_time, _plain(d)) for _, c, m, d in reader.iter_decoded_messages()]


def test_talker_values_equal_mcap_ros2():
    # rosbags 0.11.9 yields no messages from this 2020 go-written file, so mcap_ros2 is the reference
    theirs = _mcap_ros2_messages(BAGS / "talker" / "talker.mcap")
    ours = [(m.topic, m.log_time_ns, _plain(m.msg)) for m in BagReader(BAGS / "talker").messages()]
    assert len(ours) == 20 and sorted(ours, key=repr) == sorted(theirs, key=repr)


@pytest.mark.parametrize("name", ["cdr_test", "wbag"])
def test_values_equal_rosbags_reader(name):
    theirs = _rosbags_messages([BAGS / name])
    ours = [(m.topic, m.log_time_ns, _plain(m.msg)) for m in BagReader(BAGS / name).messages()]
    key = lambda item: (item[1], item[0], repr(item[2]))  # noqa: E731 - sort ties identically
    assert sorted(ours, key=key) == sorted(theirs, key=key)


def test_multiple_files_without_metadata_equal_mcap_ros2_file_by_file():
    folder = BAGS / "multiple_files"
    ours = [(m.topic, m.log_time_ns, _plain(m.msg)) for m in BagReader(folder).messages()]
    theirs = [item for path in sorted(folder.glob("*.mcap")) for item in _mcap_ros2_messages(path)]
    assert len(ours) == 3177
    assert sorted(ours, key=repr) == sorted(theirs, key=repr)
    assert [x[1] for x in ours] == sorted(x[1] for x in theirs)  # merged across files in time order

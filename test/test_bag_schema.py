"""msg_defs/ against the installed interfaces; schema text and RIHS01 hashes against references."""
from __future__ import annotations

import importlib
import json
import os
from pathlib import Path

import pytest
from mcap_ros2._dynamic import generate_dynamic
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.msg import get_types_from_msg

from tyre_node.bag import cdr_size, schema

from _paths import BAGS

SHARE = Path(os.environ.get("AMENT_PREFIX_PATH", str(Path(__file__).parents[1] / ".venv"))).joinpath("share")
RECORDED = ["sensor_msgs/msg/JointState", "geometry_msgs/msg/WrenchStamped",
            "diagnostic_msgs/msg/DiagnosticArray", "rcl_interfaces/msg/ParameterEvent",
            "rosgraph_msgs/msg/Clock"]
MSG_DEFS = schema.msg_defs_types()


def _python_class(type_name: str):
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def test_msg_defs_holds_every_recorded_type_and_dependency():
    for type_name in RECORDED:
        text = schema.message_definition(type_name)  # names every dependency once, in "MSG: " lines
        needed = [type_name, *(schema.normalize_type_name(line[5:]) for line in text.splitlines()
                               if line.startswith("MSG: "))]
        missing = [t for t in needed if t not in MSG_DEFS]
        assert not missing, f"{type_name} needs {missing} in msg_defs/"
        for t in needed:  # resolved from the repository, not from the share/ fallback
            assert schema.msg_file(t).is_relative_to(schema.msg_defs_dir())


@pytest.mark.parametrize("type_name", MSG_DEFS)
def test_msg_defs_file_equals_installed_share_file(type_name):
    pkg, _, name = type_name.split("/")
    installed = SHARE / pkg / "msg" / f"{name}.msg"
    assert (schema.msg_defs_dir() / pkg / "msg" / f"{name}.msg").read_bytes() == installed.read_bytes()


@pytest.mark.parametrize("type_name", MSG_DEFS)
def test_fields_match_the_rclpy_message_class(type_name):
    cls = _python_class(type_name)
    placeholder = "structure_needs_at_least_one_member"  # of an empty struct, on either side or not
    ours = [n for n, _ in schema.typestore(type_name).fielddefs[type_name][1] if n != placeholder]
    assert ours == [n for n in cls.get_fields_and_field_types() if n != placeholder]


@pytest.mark.parametrize("type_name", MSG_DEFS)
def test_type_hash_equals_installed_type_description(type_name):
    pkg, _, name = type_name.split("/")
    reference = json.loads((SHARE / pkg / "msg" / f"{name}.json").read_text())
    expected = next(h["hash_string"] for h in reference["type_hashes"] if h["type_name"] == type_name)
    assert schema.type_hash(type_name) == expected


def test_type_hash_of_every_installed_message_type():
    """The hasher is general: all installed .msg types (bounded strings, fixed arrays, constants)."""
    checked = 0
    for json_path in sorted(SHARE.glob("*/msg/*.json")):
        type_name = f"{json_path.parent.parent.name}/msg/{json_path.stem}"
        if not (json_path.with_suffix(".msg")).is_file():
            continue
        reference = json.loads(json_path.read_text())
        expected = next(h["hash_string"] for h in reference["type_hashes"] if h["type_name"] == type_name)
        assert schema.type_hash(type_name) == expected, type_name
        checked += 1
    assert checked > 100


@pytest.mark.parametrize("type_name", RECORDED)
def test_type_hash_equals_rosbags_jazzy_typestore(type_name):
    assert schema.type_hash(type_name) == get_typestore(Stores.ROS2_JAZZY).hash_rihs01(type_name)


@pytest.mark.parametrize("type_name", RECORDED)
def test_schema_text_is_parsed_by_mcap_ros2_and_rosbags(type_name):
    text = schema.message_definition(type_name)
    assert type_name in generate_dynamic(type_name, text)
    # rosbags parses each MSG: section; registering them must reproduce the Jazzy hash
    store = get_typestore(Stores.EMPTY)  # only builtin Time/Duration
    sections = text.split("\n" + schema.SEPARATOR + "\n")
    types = get_types_from_msg(sections[0], type_name)
    for section in sections[1:]:
        header, body = section.split("\n", 1)
        assert header.startswith("MSG: ")
        pkg, name = header[5:].split("/")
        types.update(get_types_from_msg(body, f"{pkg}/msg/{name}"))
    store.register({k: v for k, v in types.items() if k not in store.types})
    assert store.hash_rihs01(type_name) == schema.type_hash(type_name)


def test_schema_text_layout_matches_rosbag2_writer():
    text = schema.message_definition("geometry_msgs/msg/WrenchStamped")
    headers = [line for line in text.splitlines() if line.startswith("MSG: ")]
    # rosbag2 walks dependencies depth first in sorted order, each once
    assert headers == ["MSG: geometry_msgs/Wrench", "MSG: geometry_msgs/Vector3",
                       "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    assert text.startswith((SHARE / "geometry_msgs/msg/WrenchStamped.msg").read_text())
    assert "\n\n" + schema.SEPARATOR + "\nMSG: geometry_msgs/Wrench\n" in text


def test_rosbag2_schema_matches_ours_for_a_type_it_recorded():
    """cdr_test was written by rosbag2: its Arrays schema has the same layout rules as ours."""
    from mcap.reader import make_reader
    with open(BAGS / "cdr_test" / "cdr_test_0.mcap", "rb") as f:
        schemas = make_reader(f).get_summary().schemas.values()
    arrays = next(s for s in schemas if s.name == "test_msgs/msg/Arrays").data.decode()
    headers = [line for line in arrays.splitlines() if line.startswith("MSG: ")]
    assert headers == sorted(headers)  # sorted, once each
    assert "\n\n" + schema.SEPARATOR + "\nMSG: test_msgs/BasicTypes\n" in arrays


def test_exact_cdr_length_matches_rosbags_serializer():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    store = get_typestore(Stores.ROS2_JAZZY)
    for names, positions, velocity in [([], [], []), (["a"], [1.0], []), (["ab", "c"], [1.0, 2.0], [3.0, 4.0]),
                                       (["slip_ratio", "slip_angle", "vertical_load"], [0.1, 0.02, 4e3], [])]:
        msg = JointState(name=names, position=positions, velocity=velocity)
        msg.header.frame_id = "fl"
        data = cdr_size.trim("sensor_msgs/msg/JointState", msg, serialize_message(msg))
        decoded = store.deserialize_cdr(data, "sensor_msgs/msg/JointState")
        assert len(data) == len(store.serialize_cdr(decoded, "sensor_msgs/msg/JointState"))
        assert list(decoded.name) == names and list(decoded.position) == positions
    assert not cdr_size.needs_trim("geometry_msgs/msg/WrenchStamped")
    assert cdr_size.needs_trim("rcl_interfaces/msg/ParameterEvent")


def test_rosbag2_writes_msg_files_verbatim_and_rosbags_normalises():
    """The measured reason message_definition stays ours. In the ParameterEvent schema a real
    rosbag2 wrote (talker bag), the main text and the Parameter and ParameterValue sections are
    our msg_defs/ files byte for byte (comments, blank lines; the 2020 writer dropped each
    file's final newline); rosbags' generate_msgdef gives none of them (normalised text)."""
    from mcap.reader import make_reader
    type_name = "rcl_interfaces/msg/ParameterEvent"
    with open(BAGS / "talker" / "talker.mcap", "rb") as f:
        written = next(s for s in make_reader(f).get_summary().schemas.values() if s.name == type_name)
    sections = written.data.decode().split("\n" + schema.SEPARATOR + "\n")
    bodies = {sections[0]} | {section.split("\n", 1)[1] for section in sections[1:]}
    generated = schema.typestore(type_name).generate_msgdef(type_name)[0]
    rosbags_bodies = {generated.split("\n" + schema.SEPARATOR + "\n")[0]} | {
        section.split("\n", 1)[1] for section in generated.split("\n" + schema.SEPARATOR + "\n")[1:]}
    for t in (type_name, "rcl_interfaces/msg/Parameter", "rcl_interfaces/msg/ParameterValue"):
        verbatim = schema.msg_text(t)
        assert verbatim.rstrip("\n") in bodies, t
        assert "#" in verbatim and verbatim.rstrip("\n") not in rosbags_bodies, t
    assert not bodies & rosbags_bodies

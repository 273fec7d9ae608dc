"""Message definitions from `msg_defs/`: the rosbags type store, RIHS01 hashes and ros2msg schema text.

The parsing and hashing are rosbags': every `.msg` file in `msg_defs/` is parsed with
`rosbags.typesys.get_types_from_msg` and registered in one `Typestore`, whose `hash_rihs01` gives
the REP-2011 type hash (what `ros2 topic info -v` prints and rosbag2 stores as `topic_type_hash`).
Types that are not in `msg_defs/` are read from `<prefix>/share/<pkg>/msg/` of AMENT_PREFIX_PATH
as a fallback and registered on first use.

Kept here, with its measured reason: `message_definition`, the MCAP `ros2msg` schema text. rosbag2
(Jazzy, `LocalMessageDefinitionSource`) writes the `.msg` files as they are, byte for byte: the
main text, then for every dependency (depth first, sorted, each once) a newline, 80 `=`,
`MSG: pkg/Type` and that type's verbatim text. rosbags' `Typestore.generate_msgdef` writes a
normalised text instead (comments and blank lines dropped, constants and fields re-spelled, other
section order). Measured on the rosbag2-written `test/data/bags/talker` and `cdr_test` bags:
our text equals rosbag2's schema bytes for every schema, `generate_msgdef`'s equals none of them
(test_bag_schema.py::test_schema_text_equals_rosbag2_bytes_and_rosbags_normalises).

No rclpy here: this module runs where only the bag files and `msg_defs/` exist.
"""
from __future__ import annotations

import functools
import threading
from pathlib import Path
from typing import Any

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from tyre_node.resources import ResourceNotFound, install_prefixes, package_share

SEPARATOR = "=" * 80
_REGISTER_LOCK = threading.Lock()


class UnknownMessageType(LookupError):
    """No .msg definition for a type name, in msg_defs/ or the installed share/ folders."""


def normalize_type_name(type_name: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type'."""
    parts = type_name.strip("/").split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg":
        return "/".join(parts)
    raise UnknownMessageType(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")


def msg_defs_dir() -> Path:
    """The package's msg_defs/ folder: a checkout's, or share/tyre_node/msg_defs/ of an install
    (found like config/, by `tyre_node.resources.package_share`)."""
    return package_share() / "msg_defs"


def msg_defs_types() -> list[str]:
    """Every type kept in the package's msg_defs/ folder."""
    return sorted(f"{p.parent.parent.name}/msg/{p.stem}" for p in msg_defs_dir().glob("*/msg/*.msg"))


def _search_roots() -> list[Path]:
    try:
        roots = [msg_defs_dir()]
    except ResourceNotFound:  # no package share: only the ROS installs' own definitions
        roots = []
    return roots + [prefix / "share" for prefix in install_prefixes()]


def msg_file(type_name: str) -> Path:
    """The .msg file of a type: msg_defs/ first, then installed share/ folders."""
    pkg, _, name = normalize_type_name(type_name).split("/")
    for root in _search_roots():
        candidate = root / pkg / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    raise UnknownMessageType(f"no .msg definition for {type_name} in msg_defs/ or share/")


@functools.lru_cache(maxsize=None)
def msg_text(type_name: str) -> str:
    """The verbatim .msg text of a type."""
    return msg_file(type_name).read_text(encoding="utf-8")


def _parse_msg(text: str, type_name: str) -> dict:
    """rosbags' .msg parse, with `char` read as rosidl reads it in a .msg file: uint8.

    Measured reason: rosbags 0.11.9 keeps a .msg `char` as the IDL char (FieldType 13), so its
    `hash_rihs01` of e.g. rmw_dds_common/msg/Gid (`char[16] data`) is RIHS01_a8e2f2bd... where
    the installed Gid.json says RIHS01_ab6f21cf... (rosidl maps .msg char to uint8, id 3). Both
    are one byte in CDR, so only the hash changes (test_type_hash_of_every_installed_message_type).
    """
    def as_uint8(desc: Any) -> Any:
        node, rest = desc
        if node == Nodetype.BASE:
            return (node, ("uint8", rest[1])) if rest[0] == "char" else desc
        if node in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            return (node, (as_uint8(rest[0]), rest[1]))
        return desc

    return {name: (consts, [(field, as_uint8(desc)) for field, desc in fields])
            for name, (consts, fields) in get_types_from_msg(text, type_name).items()}


@functools.lru_cache(maxsize=1)
def _store() -> Typestore:
    store = get_typestore(Stores.EMPTY)  # only rosbags' builtin_interfaces Time/Duration
    types = {}
    for type_name in msg_defs_types():
        types.update(_parse_msg(msg_text(type_name), type_name))
    store.register({k: v for k, v in types.items() if k not in store.fielddefs})
    return store


def typestore(*type_names: str) -> Typestore:
    """The rosbags type store of msg_defs/, with type_names and their dependencies registered
    (from share/ if msg_defs/ lacks them). Raises UnknownMessageType."""
    store = _store()
    pending = [normalize_type_name(t) for t in type_names]
    while pending:
        current = pending.pop()
        if current not in store.fielddefs:
            with _REGISTER_LOCK:
                if current not in store.fielddefs:
                    store.register(_parse_msg(msg_text(current), current))
        pending += [d for d in direct_dependencies(current) if d not in store.fielddefs]
    return store


def direct_dependencies(type_name: str) -> list[str]:
    """Nested types used by the fields, in order of first use, each once."""
    full = normalize_type_name(type_name)
    store = _store()
    if full not in store.fielddefs:
        typestore(full)
    seen: dict[str, None] = {}
    for _, desc in store.fielddefs[full][1]:
        element: Any = desc[1][0] if desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE) else desc
        if element[0] == Nodetype.NAME:
            seen.setdefault(str(element[1]), None)
    return list(seen)


def _short_name(full: str) -> str:
    pkg, _, name = full.split("/")
    return f"{pkg}/{name}"


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The ros2msg schema text rosbag2 writes for a type (verbatim main text + `MSG:` sections).

    Same walk as rosbag2's LocalMessageDefinitionSource::get_full_text: depth first, the
    dependencies of each type in sorted order, every dependency once.
    """
    seen: set[str] = set()

    def append_recursive(current: str) -> str:
        text = msg_text(current)
        for dep in sorted(direct_dependencies(current), key=_short_name):
            if dep not in seen:
                seen.add(dep)
                text += f"\n{SEPARATOR}\nMSG: {_short_name(dep)}\n" + append_recursive(dep)
        return text

    return append_recursive(normalize_type_name(type_name))


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01 hash string of a type, e.g. 'RIHS01_8dc3de...' (rosbags' `hash_rihs01`)."""
    full = normalize_type_name(type_name)
    return typestore(full).hash_rihs01(full)

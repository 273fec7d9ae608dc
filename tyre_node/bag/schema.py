"""ros2msg schema text and RIHS01 type hashes, built from the `.msg` files in `msg_defs/`.

The schema text is the concatenated form rosbag2 (Jazzy, `LocalMessageDefinitionSource`) writes
into MCAP `ros2msg` schemas: the main definition, then for every dependency (depth first, sorted,
each type once) a newline, 80 `=`, `MSG: pkg/Type` and that type's .msg text.

The type hash is the RIHS01 hash of REP-2011 (what `ros2 topic info -v` prints and rosbag2 stores
as `topic_type_hash`): sha256 over the compact JSON of the type description (fields with their
FieldType ids, capacities and nested type names, plus all referenced types sorted by name).

No rclpy here: this module runs where only the bag files and `msg_defs/` exist. Types that are not
in `msg_defs/` are looked up under `<prefix>/share/<pkg>/msg/` of AMENT_PREFIX_PATH as a fallback.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from tyre_node.resources import ResourceNotFound, package_share

SEPARATOR = "=" * 80


# type_description_interfaces/msg/FieldType constants.
_PRIMITIVE_TYPE_IDS: dict[str, int] = {
    "int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7,
    "int64": 8, "uint64": 9, "float32": 10, "float64": 11, "char": 3,  # .msg char is uint8
    "bool": 15, "byte": 16, "string": 17, "wstring": 18,
}
_NESTED_TYPE_ID = 1
_BOUNDED_STRING_ID = {"string": 21, "wstring": 22}
_ARRAY_OFFSET = 48            # T[N]
_BOUNDED_SEQUENCE_OFFSET = 96  # T[<=N]
_SEQUENCE_OFFSET = 144        # T[]

_FIELD_TYPE_RE = re.compile(
    r"^(?P<base>[A-Za-z][A-Za-z0-9_/]*)(?:<=(?P<strcap>\d+))?(?P<array>\[(?P<arrcap><=)?(?P<n>\d*)\])?$")


class UnknownMessageType(LookupError):
    """No .msg definition for a type name, in msg_defs/ or the installed share/ folders."""


@dataclass(frozen=True)
class FieldSpec:
    """One field of a .msg file, in type-description terms."""

    name: str
    type_id: int
    capacity: int
    string_capacity: int
    nested_type_name: str  # "pkg/msg/Type", or "" for primitives


def normalize_type_name(type_name: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type'."""
    parts = type_name.strip("/").split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg":
        return "/".join(parts)
    raise UnknownMessageType(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")


def _search_roots() -> list[Path]:
    try:
        roots = [msg_defs_dir()]
    except ResourceNotFound:  # no package share: only the ROS installs' own definitions
        roots = []
    roots += [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    roots.append(Path(sys.prefix) / "share")
    return roots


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


def _field_lines(text: str) -> list[tuple[str, str]]:
    """(type token, field name) of every field line; constants (NAME=value) are skipped."""
    fields = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip() if not _is_string_constant(raw) else ""
        if not line:
            continue
        tokens = line.split(None, 2)
        if len(tokens) < 2 or "=" in tokens[1] or (len(tokens) > 2 and tokens[2].startswith("=")):
            continue  # a constant: not part of the type description
        fields.append((tokens[0], tokens[1]))
    return fields


def _is_string_constant(raw: str) -> bool:
    # `string FOO="a # b"` must not be cut at the '#'; constants are skipped anyway.
    tokens = raw.strip().split(None, 1)
    return len(tokens) == 2 and tokens[0].startswith(("string", "wstring")) and "=" in tokens[1].split(None, 1)[0]


def _resolve_nested(base: str, package: str) -> str:
    if "/" in base:
        return normalize_type_name(base)
    return f"{package}/msg/{base}"


def _field_spec(type_token: str, name: str, package: str) -> FieldSpec:
    match = _FIELD_TYPE_RE.match(type_token)
    if not match:
        raise ValueError(f"cannot parse field type {type_token!r} of field {name!r}")
    base = match["base"]
    string_capacity = int(match["strcap"]) if match["strcap"] else 0
    if base in _PRIMITIVE_TYPE_IDS:
        type_id = _BOUNDED_STRING_ID[base] if string_capacity else _PRIMITIVE_TYPE_IDS[base]
        nested = ""
    else:
        type_id, nested = _NESTED_TYPE_ID, _resolve_nested(base, package)
    capacity = 0
    if match["array"]:
        if match["arrcap"]:
            type_id += _BOUNDED_SEQUENCE_OFFSET
            capacity = int(match["n"])
        elif match["n"]:
            type_id += _ARRAY_OFFSET
            capacity = int(match["n"])
        else:
            type_id += _SEQUENCE_OFFSET
    return FieldSpec(name, type_id, capacity, string_capacity, nested)


@functools.lru_cache(maxsize=None)
def fields(type_name: str) -> tuple[FieldSpec, ...]:
    """The fields of a message type as its type description lists them."""
    full = normalize_type_name(type_name)
    package = full.split("/")[0]
    specs = tuple(_field_spec(t, n, package) for t, n in _field_lines(msg_text(full)))
    if not specs:  # rosidl gives empty structs one placeholder member
        specs = (FieldSpec("structure_needs_at_least_one_member", 3, 0, 0, ""),)
    return specs


def direct_dependencies(type_name: str) -> list[str]:
    """Nested types used by the fields, in order of first use, each once."""
    seen: dict[str, None] = {}
    for spec in fields(type_name):
        if spec.nested_type_name:
            seen.setdefault(spec.nested_type_name, None)
    return list(seen)


def all_dependencies(type_name: str) -> list[str]:
    """Every type reached from type_name (excluding itself), depth first, each once."""
    order: list[str] = []
    root = normalize_type_name(type_name)

    def visit(current: str) -> None:
        for dep in direct_dependencies(current):
            if dep != root and dep not in order:
                order.append(dep)
                visit(dep)

    visit(root)
    return order


def _short_name(full: str) -> str:
    pkg, _, name = full.split("/")
    return f"{pkg}/{name}"


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The ros2msg schema text rosbag2 writes for a type (main text + `MSG:` sections).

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


def _description(type_name: str) -> dict:
    return {
        "type_name": type_name,
        "fields": [
            {"name": f.name,
             "type": {"type_id": f.type_id, "capacity": f.capacity,
                      "string_capacity": f.string_capacity, "nested_type_name": f.nested_type_name}}
            for f in fields(type_name)
        ],
    }


def type_description(type_name: str) -> dict:
    """The hashable type description (REP-2011): no default values, references sorted by name."""
    root = normalize_type_name(type_name)
    return {
        "type_description": _description(root),
        "referenced_type_descriptions": [_description(d) for d in sorted(all_dependencies(root))],
    }


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01 hash string of a type, e.g. 'RIHS01_8dc3de...'."""
    canonical = json.dumps(type_description(type_name), ensure_ascii=True, allow_nan=False,
                           separators=(", ", ": "), sort_keys=False)
    return "RIHS01_" + hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def msg_defs_types() -> list[str]:
    """Every type kept in the package's msg_defs/ folder."""
    return sorted(f"{p.parent.parent.name}/msg/{p.stem}" for p in msg_defs_dir().glob("*/msg/*.msg"))


def msg_defs_dir() -> Path:
    """The package's msg_defs/ folder: a checkout's, or share/tyre_node/msg_defs/ of an install
    (found like config/, by `tyre_node.resources.package_share`)."""
    return package_share() / "msg_defs"

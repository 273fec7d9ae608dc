"""QoS profile text as rosbag2 stores it (channel metadata `offered_qos_profiles`, metadata.yaml).

Two encodings exist. In MCAP channel metadata we write the version-8 form (policies as integers):
rosbag2's MCAP storage reads channel QoS as version 9 only when the file holds a `serialized_metadata`
record, and assumes version 8 otherwise (rosbag2_storage_mcap `read_metadata`). Our files carry no
such record (a file cut short by a crash could not have a complete one), so version 8 is what a ROS
install reads correctly. metadata.yaml (version 9) carries the same profiles with policy names.
No rclpy here: the values are the rmw enum numbers.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import yaml

HISTORY = {"system_default": 0, "keep_last": 1, "keep_all": 2, "unknown": 3}
RELIABILITY = {"system_default": 0, "reliable": 1, "best_effort": 2, "unknown": 3, "best_available": 4}
DURABILITY = {"system_default": 0, "transient_local": 1, "volatile": 2, "unknown": 3, "best_available": 4}
LIVELINESS = {"system_default": 0, "automatic": 1, "manual_by_node": 2, "manual_by_topic": 3,
              "unknown": 4, "best_available": 5}
# RMW_DURATION_INFINITE (INT64_MAX ns) the way Jazzy rosbag2 splits it into sec/nsec.
INFINITE = {"sec": 9223372036, "nsec": 854775807}

_POLICIES = {"history": HISTORY, "reliability": RELIABILITY, "durability": DURABILITY,
             "liveliness": LIVELINESS}


@dataclass(frozen=True)
class QosProfile:
    """The offered QoS of one publisher, policies by their rmw names."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    liveliness: str = "automatic"

    def as_v8(self) -> dict:
        return {
            "history": HISTORY[self.history], "depth": self.depth,
            "reliability": RELIABILITY[self.reliability], "durability": DURABILITY[self.durability],
            "deadline": dict(INFINITE), "lifespan": dict(INFINITE),
            "liveliness": LIVELINESS[self.liveliness], "liveliness_lease_duration": dict(INFINITE),
            "avoid_ros_namespace_conventions": False,
        }


def qos_yaml(profiles: list[QosProfile] | None = None) -> str:
    """The version-8 `offered_qos_profiles` string for channel metadata (default: one reliable,
    volatile, keep_last 10 publisher, the rclpy default profile)."""
    items = [p.as_v8() for p in (profiles if profiles is not None else [QosProfile()])]
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False).strip() if items else ""


def qos_yaml_from_rclpy(profile: Any) -> str:
    """Version-8 text of an rclpy QoSProfile (duck-typed, so this module needs no rclpy)."""
    def name(policy: Any) -> str:
        return policy.name.lower()
    return qos_yaml([QosProfile(history=name(profile.history), depth=int(profile.depth),
                                reliability=name(profile.reliability),
                                durability=name(profile.durability),
                                liveliness=name(profile.liveliness))])


def v8_to_v9(text: str) -> list[dict]:
    """Channel-metadata QoS (version 8, integers) -> metadata.yaml version 9 entries (names)."""
    if not text:
        return []
    items = yaml.safe_load(text)
    if not isinstance(items, list):
        raise ValueError("offered_qos_profiles must be a YAML list")
    out = []
    for item in items:
        converted = dict(item)
        for key, table in _POLICIES.items():
            value = item.get(key)
            if isinstance(value, int):
                converted[key] = {v: k for k, v in table.items()}.get(value, "unknown")
        out.append(converted)
    return out

"""QoS profile text as rosbag2 stores it, through rosbags' `Qos` and its rosbag2 metadata dumpers.

Two encodings exist. In MCAP channel metadata we write the version-8 form (policies as integers):
rosbag2's MCAP storage reads channel QoS as version 9 only when the file holds a `serialized_metadata`
record, and assumes version 8 otherwise (rosbag2_storage_mcap `read_metadata`). Our files carry no
such record (a file cut short by a crash could not have a complete one), so version 8 is what a ROS
install reads correctly. metadata.yaml (version 9) carries the same profiles with policy names.
No rclpy here: rclpy profiles are read duck-typed, by their policy names.
"""
from __future__ import annotations

from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9, parse_qos

# RMW_DURATION_INFINITE (INT64_MAX ns) the way Jazzy rosbag2 splits it into sec/nsec.
INFINITE = QosTime(9223372036, 854775807)
# The rclpy default publisher profile: reliable, volatile, keep_last 10.
DEFAULT = Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE,
              INFINITE, INFINITE, QosLiveliness.AUTOMATIC, INFINITE, False)


def qos_yaml(profiles: list[Qos] | None = None) -> str:
    """The version-8 `offered_qos_profiles` string for channel metadata (default: DEFAULT)."""
    return dump_qos_v8(list(profiles) if profiles is not None else [DEFAULT])


def qos_yaml_from_rclpy(profile: Any) -> str:
    """Version-8 text of an rclpy QoSProfile (duck-typed, so this module needs no rclpy)."""
    return qos_yaml([DEFAULT._replace(
        history=QosHistory[profile.history.name], depth=int(profile.depth),
        reliability=QosReliability[profile.reliability.name],
        durability=QosDurability[profile.durability.name],
        liveliness=QosLiveliness[profile.liveliness.name])])


def v8_to_v9(text: str) -> list[dict]:
    """Channel-metadata QoS (version 8, integers) -> metadata.yaml version 9 entries (names).
    Raises ValueError for text that is not a list of QoS profiles (YAML is parsed safe, no tags)."""
    try:
        return [dict(item) for item in dump_qos_v9(parse_qos(text))]
    except (ReaderError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"offered_qos_profiles is not a list of QoS profiles: {exc}") from None

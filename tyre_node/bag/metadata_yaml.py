"""rosbag2 `metadata.yaml` (version 9, the Jazzy format) writing and tolerant reading.

Reading accepts every version the shared test bags use (4, 7, 9) and never evaluates YAML tags
(yaml.safe_load). Only the fields this project needs are interpreted.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from tyre_node.bag.qos import v8_to_v9
from tyre_node.files import write_atomic

FILE_NAME = "metadata.yaml"
VERSION = 9
ROS_DISTRO = "jazzy"


@dataclass(frozen=True)
class FileInfo:
    path: str
    start_ns: int
    duration_ns: int
    message_count: int


@dataclass
class TopicSummary:
    """A topic of a bag: what the reader reports per topic and metadata.yaml lists (QoS as the
    version-8 text of the channel metadata)."""
    name: str
    type_name: str
    count: int = 0
    offered_qos_profiles: str = ""
    type_hash: str = ""


@dataclass
class BagMetadata:
    files: list[FileInfo]
    topics: list[TopicSummary]
    custom_data: dict[str, str] = field(default_factory=dict)


def to_dict(meta: BagMetadata) -> dict:
    """The `rosbag2_bagfile_information` mapping."""
    starts = [f.start_ns for f in meta.files if f.message_count]
    ends = [f.start_ns + f.duration_ns for f in meta.files if f.message_count]
    start = min(starts) if starts else 0
    return {
        "version": VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": (max(ends) - start) if ends else 0},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.message_count for f in meta.files),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type_name, "serialization_format": "cdr",
                                "offered_qos_profiles": v8_to_v9(t.offered_qos_profiles),
                                "type_description_hash": t.type_hash},
             "message_count": t.count}
            for t in meta.topics],
        # chunk compression is inside MCAP (storage level); rosbag2 reports no file compression
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in meta.files],
        "files": [{"path": f.path, "starting_time": {"nanoseconds_since_epoch": f.start_ns},
                   "duration": {"nanoseconds": f.duration_ns}, "message_count": f.message_count}
                  for f in meta.files],
        "custom_data": dict(meta.custom_data) or None,
        "ros_distro": ROS_DISTRO,
    }


def write(folder: Path, meta: BagMetadata) -> Path:
    """Write metadata.yaml atomically (temp file + rename)."""
    text = yaml.safe_dump({"rosbag2_bagfile_information": to_dict(meta)}, sort_keys=False,
                          default_flow_style=False, allow_unicode=True, width=2**31 - 1)
    return write_atomic(Path(folder) / FILE_NAME, text.encode("utf-8"))


def read(folder: Path) -> dict | None:
    """The `rosbag2_bagfile_information` mapping of a folder, or None if there is no file.
    Raises ValueError for a file that is not rosbag2 metadata."""
    path = Path(folder) / FILE_NAME
    if not path.is_file():
        return None
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML: {exc}") from None
    info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise ValueError(f"{path}: no rosbag2_bagfile_information mapping")
    return info

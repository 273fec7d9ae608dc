"""Read rosbag2 MCAP recordings without rclpy or a running ROS graph.

`BagReader` takes a recording folder (with or without metadata.yaml), one .mcap file, or several,
and iterates decoded messages of all files in log-time order (mcap's indexed reader; mcap_ros2
decodes CDR from the ros2msg schema in the file). A file that was cut short (crash, kill -9, full
disk) has no summary: it is read with mcap's stream reader up to the last complete record.

Files are untrusted input: records are size-limited, YAML is read with safe_load, nothing is
unpickled, and a message that cannot be decoded is yielded with `msg=None` and counted.
"""
from __future__ import annotations

import dataclasses
import heapq
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Iterable, Iterator, NamedTuple, Sequence

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from tyre_node.bag import metadata_yaml
from tyre_node.bag.metadata_yaml import TopicSummary
from tyre_node.contract import PROVENANCE_RECORD

RECORD_SIZE_LIMIT = 1 << 30  # no single record of ours comes near 1 GiB; refuse absurd lengths
_MAGIC = b"\x89MCAP0\r\n"


def stamp_ns(msg: Any) -> int:
    """header.stamp of a decoded stamped message, in ns."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


class BagError(Exception):
    """A path that is not a readable bag (missing, not MCAP, empty folder)."""


class BagMessage(NamedTuple):
    """One message. `msg` is the decoded object (attribute access), None if undecodable or not
    decoded (`messages(decode=False)`: `BagReader.decode` decodes it later). A named tuple, not a
    frozen dataclass: a replay makes two million of these, and the dataclass's __init__ cost 2.8 us
    each against 0.8 us (timeit, same run)."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    msg: Any
    source: tuple[int, Schema | None, Channel] | None = None  # (file index, schema, channel) for decode()

    def __repr__(self) -> str:
        return (f"BagMessage(topic={self.topic!r}, type_name={self.type_name!r}, log_time_ns={self.log_time_ns}, "
                f"publish_time_ns={self.publish_time_ns}, {len(self.data)} bytes, msg={self.msg!r})")


@dataclass
class FileReport:
    """What one file holds and whether it was finished properly."""

    path: Path
    closed_cleanly: bool
    profile: str = ""
    library: str = ""
    messages: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    error: str | None = None  # why the file is not clean (e.g. truncated record)
    topics: dict[str, TopicSummary] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)


def _natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def resolve_files(paths: str | Path | Sequence[str | Path]) -> tuple[list[Path], list[Path]]:
    """(mcap files, folders) named by a folder, a file or a list of them."""
    items = [paths] if isinstance(paths, (str, Path)) else list(paths)
    files: list[Path] = []
    folders: list[Path] = []
    for item in map(Path, items):
        if item.is_dir():
            folders.append(item)
            files.extend(_folder_files(item))
        elif item.is_file():
            files.append(item)
        else:
            raise BagError(f"no such bag file or folder: {item}")
    if not files:
        raise BagError(f"no .mcap files in {', '.join(map(str, items))}")
    return files, folders


def _folder_files(folder: Path) -> list[Path]:
    try:
        info = metadata_yaml.read(folder)
    except ValueError:
        info = None  # a damaged metadata.yaml must not hide the data files
    found = sorted(folder.glob("*.mcap"), key=_natural_key)
    if info and info.get("relative_file_paths"):
        listed = [folder / Path(str(p)).name for p in info["relative_file_paths"]]
        listed = [p for p in listed if p.is_file()]
        return listed + [p for p in found if p not in listed]
    return found


class _FileSource:
    """Messages of one file in log-time order, indexed if the file is clean."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.report = self._scan()

    # -------------------------------------------------------------- inspection
    def _scan(self) -> FileReport:
        with open(self.path, "rb") as stream:
            if stream.read(len(_MAGIC)) != _MAGIC:
                raise BagError(f"{self.path} is not an MCAP file")
            if self._has_trailing_magic(stream):
                try:
                    return self._scan_indexed(stream)
                except (McapError, ValueError, OSError, EOFError, KeyError, struct.error) as exc:
                    reason = f"summary unreadable ({exc}); read as a stream"
                    return self._scan_stream(stream, reason)
            return self._scan_stream(stream, "no footer: file was not closed (truncated)")

    @staticmethod
    def _has_trailing_magic(stream: IO[bytes]) -> bool:
        stream.seek(0, 2)
        if stream.tell() < 2 * len(_MAGIC):
            return False
        stream.seek(-len(_MAGIC), 2)
        found = stream.read(len(_MAGIC)) == _MAGIC
        stream.seek(0)
        return found

    def _scan_indexed(self, stream: IO[bytes]) -> FileReport:
        stream.seek(0)
        reader = SeekingReader(stream, record_size_limit=RECORD_SIZE_LIMIT)
        header = reader.get_header()
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise McapError("no summary statistics")
        report = FileReport(self.path, True, header.profile, header.library)
        stats = summary.statistics
        report.messages = stats.message_count
        if stats.message_count:
            report.start_ns, report.end_ns = stats.message_start_time, stats.message_end_time
        for channel_id, channel in summary.channels.items():
            topic = _topic_summary(channel, summary.schemas.get(channel.schema_id))
            topic.count = stats.channel_message_counts.get(channel_id, 0)
            _merge_topic(report.topics, topic)
        for record in reader.iter_metadata():
            report.metadata[record.name] = dict(record.metadata)
        for attachment in reader.iter_attachments():
            report.attachments[attachment.name] = bytes(attachment.data)
        return report

    def _scan_stream(self, stream: IO[bytes], reason: str) -> FileReport:
        report = FileReport(self.path, False, error=reason)
        for record in self._stream_records(stream, report):
            if isinstance(record, Message):
                self._count(report, record)
        return report

    def _stream_records(self, stream: IO[bytes], report: FileReport) -> Iterator[Any]:
        """Records up to the first incomplete one; keeps schemas/channels in report state."""
        stream.seek(0)
        schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._schemas = schemas
        try:
            for record in StreamReader(stream, record_size_limit=RECORD_SIZE_LIMIT).records:
                if isinstance(record, Header):
                    report.profile, report.library = record.profile, record.library
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    self._channels[record.id] = record
                    _merge_topic(report.topics, _topic_summary(record, schemas.get(record.schema_id)),
                                 count=False)
                elif isinstance(record, Metadata):
                    report.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    report.attachments[record.name] = bytes(record.data)
                elif isinstance(record, Footer):
                    return
                yield record
        except (McapError, ValueError, EOFError, OSError, KeyError, MemoryError, struct.error) as exc:
            # The end of a truncated file: everything before this record was complete.
            report.error = f"{report.error or 'truncated'}; stopped at {type(exc).__name__}: {exc}"

    def _count(self, report: FileReport, message: Message) -> None:
        channel = self._channels.get(message.channel_id)
        if channel is None:
            return
        report.messages += 1
        report.start_ns = message.log_time if report.start_ns is None else min(report.start_ns, message.log_time)
        report.end_ns = message.log_time if report.end_ns is None else max(report.end_ns, message.log_time)
        topic = report.topics.get(channel.topic)
        if topic is not None:
            topic.count += 1

    # ---------------------------------------------------------------- messages
    def raw_messages(self, topics: set[str] | None, ordered: bool = True
                     ) -> Iterator[tuple[int, int, Schema | None, Channel, Message]]:
        """(log_time, order, schema, channel, message), sorted by log time; in file order if not
        `ordered` (read straight through with mcap's stream reader, which for our bags costs about
        half of the indexed reader's time-ordered merge; `BagReader.messages` says how much)."""
        with open(self.path, "rb") as stream:
            if self.report.closed_cleanly and ordered:
                reader = SeekingReader(stream, record_size_limit=RECORD_SIZE_LIMIT)
                wanted = list(topics) if topics is not None else None
                for order, (schema, channel, message) in enumerate(
                        reader.iter_messages(topics=wanted, log_time_order=True)):
                    yield message.log_time, order, schema, channel, message
                return
            # A recovered file is read whole and sorted: its chunks need not be in time order. Read
            # unordered, a clean file goes the same way, without the sort.
            scratch = FileReport(self.path, False)
            collected = []
            for order, record in enumerate(self._stream_records(stream, scratch)):
                if not isinstance(record, Message):
                    continue
                known = self._channels.get(record.channel_id)
                if known is None or (topics is not None and known.topic not in topics):
                    continue
                item = (record.log_time, order, self._schemas.get(known.schema_id), known, record)
                if ordered:
                    collected.append(item)
                else:
                    yield item
            collected.sort(key=lambda item: (item[0], item[1]))
            yield from collected


def _topic_summary(channel: Channel, schema: Schema | None) -> TopicSummary:
    return TopicSummary(channel.topic, schema.name if schema else "",
                        offered_qos_profiles=channel.metadata.get("offered_qos_profiles", ""),
                        type_hash=channel.metadata.get("topic_type_hash", ""))


def _merge_topic(topics: dict[str, TopicSummary], topic: TopicSummary, count: bool = True) -> None:
    existing = topics.get(topic.name)
    if existing is None:
        topics[topic.name] = topic
    elif count:
        existing.count += topic.count


def _first_of_each(mappings: Iterable[dict[str, Any]]) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    for mapping in mappings:
        for name, value in mapping.items():
            merged.setdefault(name, value)
    return merged


class BagReader:
    """A recording folder, one .mcap file, or several, read as one bag."""

    def __init__(self, path: str | Path | Sequence[str | Path]) -> None:
        self.files, self.folders = resolve_files(path)
        self.metadata_yaml: dict | None = None
        for folder in self.folders:
            try:
                self.metadata_yaml = metadata_yaml.read(folder) or self.metadata_yaml
            except ValueError:
                self.metadata_yaml = None
        self._sources = [_FileSource(p) for p in self.files]
        self.decode_errors = 0
        self._decoders: dict[tuple[int, int], Any] = {}

    # ------------------------------------------------------------------ summary
    @property
    def reports(self) -> list[FileReport]:
        return [s.report for s in self._sources]

    @property
    def closed_cleanly(self) -> bool:
        """Every file has its summary; a folder also has its metadata.yaml."""
        files_ok = all(r.closed_cleanly for r in self.reports)
        return files_ok and (not self.folders or self.metadata_yaml is not None)

    @property
    def topics(self) -> dict[str, TopicSummary]:
        merged: dict[str, TopicSummary] = {}
        for report in self.reports:
            for topic in report.topics.values():
                _merge_topic(merged, dataclasses.replace(topic))
        return merged

    @property
    def message_count(self) -> int:
        return sum(r.messages for r in self.reports)

    @property
    def start_ns(self) -> int | None:
        starts = [r.start_ns for r in self.reports if r.start_ns is not None]
        return min(starts) if starts else None

    @property
    def end_ns(self) -> int | None:
        ends = [r.end_ns for r in self.reports if r.end_ns is not None]
        return max(ends) if ends else None

    @property
    def duration_ns(self) -> int:
        start, end = self.start_ns, self.end_ns
        return end - start if start is not None and end is not None else 0

    @property
    def provenance(self) -> dict[str, str]:
        """The "tyre_node" metadata record of the first file that has one (else metadata.yaml
        custom_data, else empty)."""
        for report in self.reports:
            if PROVENANCE_RECORD in report.metadata:
                return dict(report.metadata[PROVENANCE_RECORD])
        custom = (self.metadata_yaml or {}).get("custom_data")
        return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}

    @property
    def metadata_records(self) -> dict[str, dict[str, str]]:
        """Each metadata record by name, from the first file that has it."""
        return _first_of_each(r.metadata for r in self.reports)

    @property
    def attachments(self) -> dict[str, bytes]:
        """Each attachment by name, from the first file that has it."""
        return _first_of_each(r.attachments for r in self.reports)

    # ----------------------------------------------------------------- messages
    def messages(self, topics: Iterable[str] | None = None, decode: bool = True,
                 ordered: bool = True) -> Iterator[BagMessage]:
        """All messages of all files, merged in log-time order (ties: file order).

        ordered=False: file by file, each in the order it was written (for a recorder's bag nearly
        always log-time order too), for a reader that sorts by itself: a stable sort by
        `log_time_ns` of these gives exactly the ordered sequence. Measured on a 240 k-message
        bench bag (best of 3, load average 5): 1.7 s against 3.4 s for the indexed time-ordered merge.
        decode=False leaves `msg` None; `decode(message)` decodes one later."""
        wanted = set(topics) if topics is not None else None
        if not ordered:
            for index, source in enumerate(self._sources):
                for _, _, schema, channel, message in source.raw_messages(wanted, ordered=False):
                    yield self._message(index, schema, channel, message, decode)
            return
        streams = [
            ((log_time, index, order, schema, channel, message)
             for log_time, order, schema, channel, message in source.raw_messages(wanted))
            for index, source in enumerate(self._sources)]
        for _, index, _, schema, channel, message in heapq.merge(*streams, key=lambda item: item[:3]):
            yield self._message(index, schema, channel, message, decode)

    def _message(self, index: int, schema: Schema | None, channel: Channel, message: Message,
                 decode: bool) -> BagMessage:
        return BagMessage(channel.topic, schema.name if schema else "", message.log_time, message.publish_time,
                          message.data, self._decode(index, schema, channel, message.data) if decode else None,
                          (index, schema, channel))

    def decode(self, message: BagMessage) -> Any:
        """The decoded object of a message read with decode=False (None if undecodable, counted)."""
        if message.source is None:
            raise ValueError("this message was not read by this BagReader")
        return self._decode(*message.source, message.data)

    def _decode(self, file_index: int, schema: Schema | None, channel: Channel, data: bytes) -> Any:
        key = (file_index, channel.schema_id)
        if key not in self._decoders:
            try:
                self._decoders[key] = DecoderFactory().decoder_for(channel.message_encoding, schema)
            except Exception:  # noqa: BLE001 - an unparsable schema makes its messages undecodable
                self._decoders[key] = None
        decoder = self._decoders[key]
        if decoder is None:
            self.decode_errors += 1
            return None
        try:
            return decoder(data)
        except Exception:  # noqa: BLE001 - corrupt payloads are counted, not fatal
            self.decode_errors += 1
            return None


"""The recorder's writer process: frames from a pipe -> rosbag2-style MCAP files on disk.

Run as `python -m tyre_node.bag.writer_process <frames fd> <status fd>` by `Recorder.start()`.
Why a process: the mcap Writer costs ~15 us per message of pure Python; in the node's process
it competed with the 1 kHz force loop for the GIL and fell seconds behind at 20 k msgs/s.

Input: length-prefixed binary frames (see `frames.py`), never pickles. The first frame is the
JSON configuration (with the attachments), then topic declarations and messages (CDR bytes) in order.
Output: one JSON line of status per flush period and per state change, on the status fd.

The process owns the Writer, chunking, the flush period, rotation, metadata.yaml and disk-full
handling. It stops on end of file on the frames pipe, which happens both on `Recorder.close()`
and when the recording process dies (even by kill -9): everything received is written, the file
is finished (summary, footer) and metadata.yaml written, so a killed node leaves complete files.
SIGINT/SIGTERM/SIGHUP are ignored so that a Ctrl-C, a terminate or a closed terminal sent to the node's process group
cannot cut the file short; the end of the pipe is the only stop signal.
"""
from __future__ import annotations

import base64
import collections
import contextlib
import json
import os
import select
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import mcap
from mcap.data_stream import RecordBuilder
from mcap.writer import CompressionType, Writer

from tyre_node import __version__
from tyre_node.bag import frames, metadata_yaml
from tyre_node.bag.frames import Topic
from tyre_node.contract import PROVENANCE_RECORD

PROFILE = "ros2"
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
# Ignored by the writer process, and blocked from its start until then (Recorder._spawn_writer): a
# Ctrl-C, a terminate or a closed terminal sent to the node's process group must not cut the file short.
STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM, signal.SIGHUP})
_READ_SIZE = 1 << 20
_SIZE_CHECK_EVERY = 64  # messages between file size checks
# Flush a little before the period ends, so that chunk building and a late wake-up still keep
# every message older than flush_period_s on disk.
_FLUSH_MARGIN = 0.8


@dataclass
class RecorderConfig:
    """Where and how to record. Sizes in bytes, times in seconds. The writer process gets it with
    `directory` set to the recording folder (`Recorder.start()` makes that below `directory`)."""

    directory: Path
    name: str = "tyre_node"
    max_bytes: int = 512 * 2**20
    max_duration_s: float = 3600.0
    flush_period_s: float = 0.5
    queue_size: int = 100_000
    compression: str = "zstd"
    chunk_size: int | None = None  # default: max_bytes/8 clamped to [16 KiB, 1 MiB]

    def __post_init__(self) -> None:
        self.directory = Path(self.directory)
        if self.compression not in COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(COMPRESSION)}, not {self.compression!r}")
        if min(self.max_bytes, self.max_duration_s, self.flush_period_s, self.chunk_size or 1) <= 0:
            raise ValueError("max_bytes, max_duration_s, flush_period_s and chunk_size must be positive")
        if self.queue_size < 1:
            raise ValueError("queue_size must be at least 1")
        if not self.name or "/" in self.name:
            raise ValueError(f"invalid recording name {self.name!r}")

    def effective_chunk_size(self) -> int:
        if self.chunk_size:
            return self.chunk_size
        return int(min(2**20, max(16 * 2**10, self.max_bytes // 8)))


@dataclass
class FileStats:
    path: Path
    start_ns: int | None = None  # None until the first message
    end_ns: int | None = None
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=lambda: collections.defaultdict(int))


def media_type(data: bytes) -> str:
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        return "application/octet-stream"
    return "text/plain"


class CompactChunkIndexes(list):
    """A stand-in for the mcap Writer's list of chunk indexes that keeps each one as the bytes of
    its summary record (about 300 B) instead of a ChunkIndex object with a dict of offsets (about
    3 KB). The Writer keeps one per chunk until `finish()` writes the summary; with a chunk every
    flush period (0.5 s) the objects grew the writer process by about 0.3 MB per minute. The summary
    written is byte for byte the same (tested).

    Why not mcap's public options (measured 2026-12-17, mcap 1.6, tracemalloc over 3000 chunks of
    22 channels, written to a file): stock Writer 2207 B per chunk; this list 335 B;
    `Writer(index_types=IndexType.ALL & ~IndexType.MESSAGE)` 371 B, but a file without message
    index records reads as 0 messages in rosbags' AnyReader (test_bag_roundtrip's rosbags test and
    rotation test fail with it), so rosbag2-side tools would not read our bags. `chunk_size` only
    changes how many chunks there are, not the size of each index. So the private list stays, for
    the pinned mcap only: `compact_chunk_indexes` checks that it finds it and otherwise leaves the
    Writer as it is (stock memory, same file)."""

    def __init__(self) -> None:
        super().__init__()
        self._records = bytearray()
        self._count = 0

    def append(self, chunk_index: Any) -> None:  # the Writer's only mutation of its list
        builder = RecordBuilder()
        chunk_index.write(builder)
        self._records += builder.end()
        self._count += 1

    def __iter__(self) -> Iterator[Any]:  # the Writer's only read: `for index in ...: index.write(builder)`
        return iter([_SerializedRecords(bytes(self._records))] if self._count else [])

    def __len__(self) -> int:
        return self._count


class _SerializedRecords:
    """Records already serialized: `write()` copies them into a RecordBuilder as they are."""

    __slots__ = ("data",)

    def __init__(self, data: bytes) -> None:
        self.data = data

    def write(self, builder: RecordBuilder) -> None:
        builder.write(self.data)


_WRITER_CHUNK_INDEXES = "_Writer__chunk_indices"  # mcap 1.6's private list (mcap is pinned)


def compact_chunk_indexes(writer: Writer) -> bool:
    """Give `writer` a CompactChunkIndexes; False (and nothing changed) if this mcap version does
    not keep its chunk indexes where 1.6 does."""
    current = getattr(writer, _WRITER_CHUNK_INDEXES, None)
    if current.__class__ is not list or current:
        return False
    setattr(writer, _WRITER_CHUNK_INDEXES, CompactChunkIndexes())
    return True


class OpenFile:
    """One MCAP file being written: its Writer, channel ids and stats."""

    def __init__(self, path: Path, cfg: RecorderConfig, provenance: dict[str, str],
                 attachments: dict[str, bytes]) -> None:
        self.stats = FileStats(path)
        self.stream = open(path, "xb")
        try:
            self.writer = Writer(self.stream, chunk_size=cfg.effective_chunk_size(),
                                 compression=COMPRESSION[cfg.compression])
            compact_chunk_indexes(self.writer)
            self.writer.start(profile=PROFILE, library=f"tyre_node {__version__}, mcap {mcap.__version__}")
            self.writer.add_metadata(PROVENANCE_RECORD, provenance)
            now = time.time_ns()
            for name, data in attachments.items():
                self.writer.add_attachment(create_time=now, log_time=now, name=name,
                                           media_type=media_type(data), data=data)
        except BaseException:
            self.abandon()
            path.unlink(missing_ok=True)  # ours ("xb"), and holding not even its header: no part of the bag
            raise
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.sequences: dict[int, int] = {}

    def ensure_channel(self, topic: Topic) -> int:
        channel_id = self.channel_ids.get(topic.name)
        if channel_id is None:
            schema_id = self.schema_ids.get(topic.type_name)
            if schema_id is None:
                schema_id = self.writer.register_schema(topic.type_name, "ros2msg", topic.definition.encode("utf-8"))
                self.schema_ids[topic.type_name] = schema_id
            channel_id = self.writer.register_channel(
                topic.name, "cdr", schema_id,
                {"offered_qos_profiles": topic.qos_yaml, "topic_type_hash": topic.type_hash})
            self.channel_ids[topic.name] = channel_id
            self.sequences[channel_id] = 0
        return channel_id

    def add(self, topic: Topic, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        channel_id = self.channel_ids.get(topic.name) or self.ensure_channel(topic)
        sequence = self.sequences[channel_id] + 1
        self.writer.add_message(channel_id, log_time_ns, data, publish_time_ns, sequence)
        self.sequences[channel_id] = sequence  # after success: the topic's count of messages added
        stats = self.stats
        if stats.end_ns is None or log_time_ns > stats.end_ns:
            stats.end_ns = log_time_ns
        if stats.start_ns is None or log_time_ns < stats.start_ns:
            stats.start_ns = log_time_ns

    def final_stats(self) -> FileStats:
        """The stats with per-topic and total counts filled in from the sequence numbers."""
        stats = self.stats
        by_channel = {cid: name for name, cid in self.channel_ids.items()}
        stats.per_topic = collections.defaultdict(int, {by_channel[c]: n for c, n in self.sequences.items() if n})
        stats.messages = sum(stats.per_topic.values())
        return stats

    def size(self) -> int:
        return self.stream.tell()

    def flush(self) -> None:
        self.writer.flush()

    def finish(self) -> None:
        try:
            self.writer.finish()
            self.stream.flush()
            os.fsync(self.stream.fileno())
        finally:
            self.stream.close()

    def abandon(self) -> None:
        """Close after a write error without writing more (the buffer may hold what did not fit)."""
        with contextlib.suppress(OSError, ValueError):  # ValueError: already closed
            os.close(self.stream.fileno())
        with contextlib.suppress(OSError):
            self.stream.close()  # its fd is gone: this only marks the object closed


class Session:
    """The recording: files in one folder, rotation, the error state and its automatic retry."""

    def __init__(self, cfg: RecorderConfig, provenance: dict[str, str], attachments: dict[str, bytes],
                 report: Callable[[dict[str, Any]], None]) -> None:
        self.cfg = cfg
        self.provenance = provenance
        self.attachments = attachments
        self.report = report  # callable(dict): sends a status line to the parent
        self.topics: dict[int, Topic] = {}
        self.file: OpenFile | None = None
        self.finished: list[FileStats] = []
        self.bytes_done = 0
        self.messages = 0
        self.lost = 0
        self.state = "recording"
        self.error: str | None = None
        self.warnings: list[str] = []
        self.cut: list[Path] = []  # files cut by a write error, to be made whole once there is space
        self.max_duration_ns = int(cfg.max_duration_s * 1e9)

    @property
    def _open(self) -> OpenFile:
        """The open file: there is one while the state is "recording" (and right after opening)."""
        if self.file is None:
            raise RuntimeError("no recording file is open")
        return self.file

    # --------------------------------------------------------------- input
    def declare(self, topic_id: int, topic: Topic) -> None:
        self.topics[topic_id] = topic
        if self.file is not None:
            self._guarded(self.file.ensure_channel, topic)

    def add(self, topic_id: int, log_time_ns: int, publish_time_ns: int, data: bytes) -> None:
        if self.state != "recording":
            self.lost += 1
            return
        topic = self.topics.get(topic_id)
        if topic is None:
            self.lost += 1
            self.warnings.append(f"dropped a message of undeclared topic id {topic_id}")
            return
        try:
            started = self._open.stats.start_ns
            if started is not None and log_time_ns - started >= self.max_duration_ns:
                self._rotate()
            self._open.add(topic, data, log_time_ns, publish_time_ns)
        except Exception as exc:  # noqa: BLE001 - an I/O error pauses the recording, says why
            self.lost += 1  # this message; the file's others are counted by what it really holds
            self._fail(exc)
            return
        self.messages += 1
        if not self.messages % _SIZE_CHECK_EVERY and self._open.size() >= self.cfg.max_bytes:
            self._guarded(self._rotate)  # the size counts finished chunks; the open chunk is below chunk_size

    # --------------------------------------------------------------- periodic
    def tick(self) -> None:
        """Once per flush period: flush (and rotate by size), or retry after an error."""
        if self.state == "recording":
            self._guarded(self._flush_and_maybe_rotate)
            if self.cut:
                self._repair_cut()
        elif self.state == "error":
            self._retry()
        self.send_status()

    def open_first(self) -> None:
        try:
            self.cfg.directory.mkdir(parents=True, exist_ok=True)
            self._open_next_file()
        except Exception as exc:  # noqa: BLE001 — an unwritable folder pauses the recording, says why
            self._fail(exc, self.cfg.directory)
        self.send_status()

    def close(self) -> None:
        """End of input: finish the open file and write metadata.yaml."""
        if self.state == "recording":
            self._guarded(self._finish_file)
        if self.state == "recording":
            self.state = "stopped"
        if self.cut:
            self._repair_cut()
        if self.finished and self.cfg.directory.is_dir():
            try:
                metadata_yaml.write(self.cfg.directory, self._bag_metadata())
            except OSError as exc:
                self._fail(exc, self.cfg.directory / metadata_yaml.FILE_NAME)
        self.send_status()

    def send_status(self) -> None:
        current = self.file
        try:
            open_bytes = current.size() if current is not None else 0
        except (OSError, ValueError):
            open_bytes = 0
        warnings, self.warnings = self.warnings, []
        self.report({"state": self.state, "error": self.error,
                     "files": len(self.finished) + (1 if current is not None else 0),
                     "bytes": self.bytes_done + open_bytes, "messages": self.messages, "lost": self.lost,
                     "warnings": warnings[-20:]})

    # --------------------------------------------------------------- files
    def _flush_and_maybe_rotate(self) -> None:
        current = self._open  # (every declared topic has its channel: declare() and _open_next_file())
        current.flush()
        if current.size() >= self.cfg.max_bytes:
            self._rotate()

    def _rotate(self) -> None:
        self._finish_file()
        self._open_next_file()

    def _open_next_file(self) -> None:
        path = self.cfg.directory / f"{self.cfg.name}_{len(self.finished)}.mcap"
        opened = OpenFile(path, self.cfg, self.provenance, self.attachments)
        try:
            for topic in self.topics.values():
                opened.ensure_channel(topic)
            opened.flush()  # header, provenance and attachments reach the disk at once
        except BaseException:
            opened.abandon()
            path.unlink(missing_ok=True)  # a file that holds not even its header is no part of the bag
            raise
        self.file = opened

    def _finish_file(self) -> None:
        current, self.file = self.file, None
        if current is None:
            return
        current.finish()
        self.finished.append(current.final_stats())
        self.bytes_done += current.stats.path.stat().st_size

    # --------------------------------------------------------------- errors
    def _guarded(self, fn: Callable[..., Any], *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 - keep the process alive and say why
            self._fail(exc)

    def _fail(self, exc: BaseException, where: Path | None = None) -> None:
        broken, self.file = self.file, None
        if where is None:
            where = broken.stats.path if broken is not None else self.cfg.directory
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        self.error = (f"cannot write {where}: {reason} (recording paused, retried every "
                      f"{self.cfg.flush_period_s:g} s; messages meanwhile are dropped)")
        self.state = "error"
        if broken is not None:
            broken.abandon()
            self._keep_broken(broken.final_stats())
        self.send_status()

    def _keep_broken(self, stats: FileStats) -> None:
        """A file cut by the error stays in the bag with what it really holds (read back)."""
        from tyre_node.bag.reader import BagReader  # only on this error path

        try:
            on_disk = BagReader(stats.path).reports[0]
            kept = on_disk.messages
            stats.per_topic = collections.defaultdict(int, {t: s.count for t, s in on_disk.topics.items()})
            stats.start_ns, stats.end_ns = on_disk.start_ns, on_disk.end_ns
        except Exception:  # noqa: BLE001 - nothing readable: the header itself was cut
            kept = 0
            stats.per_topic = collections.defaultdict(int)
        self.lost += stats.messages - kept
        self.messages -= stats.messages - kept
        stats.messages = kept
        self.finished.append(stats)
        self.cut.append(stats.path)
        with contextlib.suppress(OSError):
            self.bytes_done += stats.path.stat().st_size

    def _repair_cut(self) -> None:
        """Make the files cut by a write error whole (`tyre bag repair`, in place), so that the
        bag reads as one without a manual step. A repair that fails (the disk is still too full
        for the copy) is tried again at the next flush period."""
        from tyre_node.bag.repair import repair_file  # only after a write error

        for path in list(self.cut):
            try:
                repair_file(path, keep_backup=False)
            except Exception as exc:  # noqa: BLE001 - e.g. still no space: the file stays cut for now
                self.warnings.append(f"{path.name} is still cut short, repair retried: {exc}")
                continue
            self.cut.remove(path)
            self.warnings.append(f"{path.name}, cut by the write error, repaired")

    def _retry(self) -> None:
        try:
            self.cfg.directory.mkdir(parents=True, exist_ok=True)
            self._open_next_file()
        except Exception:  # noqa: BLE001 - still no space: try again next period
            return
        self.warnings.append(f"recording resumed in {self._open.stats.path.name} "
                             f"({self.lost} messages lost so far)")
        self.state, self.error = "recording", None
        self._repair_cut()

    # --------------------------------------------------------------- metadata
    def _bag_metadata(self) -> metadata_yaml.BagMetadata:
        files = [metadata_yaml.FileInfo(s.path.name, s.start_ns or 0, (s.end_ns or 0) - (s.start_ns or 0), s.messages)
                 for s in self.finished]
        counts: collections.Counter[str] = collections.Counter()
        for stats in self.finished:
            counts.update(stats.per_topic)
        seen: dict[str, Topic] = {}
        for topic in self.topics.values():
            seen.setdefault(topic.name, topic)
        return metadata_yaml.BagMetadata(
            files=files,
            topics=[metadata_yaml.TopicSummary(t.name, t.type_name, counts[t.name], t.qos_yaml, t.type_hash)
                    for t in seen.values()],
            custom_data=dict(self.provenance))


# ------------------------------------------------------------------- the process
class _StatusPipe:
    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __call__(self, status: dict) -> None:
        if self.fd < 0:
            return
        line = json.dumps(status).encode("utf-8") + b"\n"
        try:
            view = memoryview(line)
            while view:
                view = view[os.write(self.fd, view):]
        except OSError:  # the parent is gone: nobody to tell, the files still get finished
            os.close(self.fd)
            self.fd = -1


def _read_config(fd: int) -> tuple[RecorderConfig, dict[str, str], dict[str, bytes], bytes]:
    """The first frame (configuration, provenance, attachments) and whatever bytes followed it."""
    pending = b""
    while (frame := frames.first_frame(pending))[0] is None:
        chunk = os.read(fd, _READ_SIZE)
        if not chunk:
            raise EOFError("the recorder closed the pipe before sending a configuration")
        pending += chunk
    kind, payload, end = frame
    pending = pending[end:]
    if kind != frames.CONFIG:
        raise ValueError(f"expected a configuration frame, got kind {kind}")
    data = json.loads(payload.decode("utf-8"))
    provenance = {str(k): str(v) for k, v in dict(data.pop("provenance")).items()}
    attachments = {str(k): base64.b64decode(v, validate=True) for k, v in dict(data.pop("attachments")).items()}
    return RecorderConfig(**data), provenance, attachments, pending


def run(frames_fd: int, status_fd: int) -> int:
    report = _StatusPipe(status_fd)
    cfg, provenance, attachments, pending = _read_config(frames_fd)
    session = Session(cfg, provenance, attachments, report)
    session.open_first()
    period = cfg.flush_period_s * _FLUSH_MARGIN
    next_tick = time.monotonic() + period
    parser = frames.Parser(session.declare, session.add)
    parser.feed(pending)
    eof = False
    while not eof:
        timeout = next_tick - time.monotonic()
        if timeout > 0 and select.select([frames_fd], [], [], timeout)[0]:
            chunk = os.read(frames_fd, _READ_SIZE)
            eof = not chunk
            parser.feed(chunk)
        if time.monotonic() >= next_tick:
            session.tick()
            next_tick = time.monotonic() + period
    if parser.error:
        session.warnings.append(f"frames after a malformed one ignored: {parser.error}")
    if parser.leftover:
        session.warnings.append(f"{parser.leftover} bytes of an incomplete last frame ignored")
    session.close()
    return 0 if session.state == "stopped" else 1


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m tyre_node.bag.writer_process <frames fd> <status fd>", file=sys.stderr)
        return 2
    for sig in STOP_SIGNALS:  # the end of the pipe is the stop signal
        signal.signal(sig, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)  # blocked by the parent until now (recorder.py)
    return run(int(args[0]), int(args[1]))


if __name__ == "__main__":
    sys.exit(main())

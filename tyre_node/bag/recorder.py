"""rosbag2-compatible MCAP recorder whose file writing runs in a separate writer process.

Why a process: writing MCAP in Python costs ~15 us per message (mcap Writer) plus ~14 us to
serialize an rclpy object; at 4 wheels x 1 kHz (~20 k msgs/s) a writer thread in the node's
process competed with the force loop for the GIL and fell seconds behind.

In the caller's process, `Recorder.write()` only appends to a bounded deque (or counts a drop);
a feeder thread serializes rclpy objects if it must (most callers hand over CDR bytes), packs
length-prefixed binary frames (`frames.py`: topic id, times, CDR bytes; never pickles) and writes
them to an OS pipe in batches (os.write releases the GIL). The writer process
(`writer_process.py`) owns the mcap Writer, chunking, the flush period, rotation, metadata.yaml
and disk-full handling, and sends its status back over a second pipe, read by a status thread.

Crash safety: when the recording process dies, even by kill -9, the writer sees the end of the
pipe, writes everything it received, finishes the file and writes metadata.yaml; only what was
still in the deque (a few ms) is lost. The writer stays in the caller's process group, so a kill
of the whole group also kills it: then up to one flush period is lost and `tyre bag repair`
completes the files. A disk that fills up (or an unwritable folder) sets state "error": writes
are dropped and counted while the writer retries every flush period, and recording resumes in a
new file `<name>_<n+1>.mcap` when space returns; the file the error cut short is then repaired in
place (as `tyre bag repair` does), so the bag reads whole without a manual step.

Each file carries: profile "ros2", ros2msg schemas built from msg_defs/, cdr channels with
`offered_qos_profiles` and `topic_type_hash`, a "tyre_node" metadata record with the provenance
and the provenance attachments (e.g. the .tir text).
"""
from __future__ import annotations

import base64
import collections
import contextlib
import dataclasses
import datetime as _dt
import fcntl
import functools
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tyre_node.bag import cdr_size, frames, schema
from tyre_node.bag.qos import qos_yaml as default_qos_yaml
from tyre_node.bag.writer_process import STOP_SIGNALS, RecorderConfig

_IDLE_SLEEP_S = 0.02  # feeder poll period when the queue is empty: the latency to the pipe. Not
# shorter: each wake-up takes the GIL from the serving loop (a 2 ms period cost it ~25 % of its time)
_BATCH_MESSAGES = 4096  # messages per pipe write at most
_BATCH_BYTES = 1 << 20
_PIPE_BYTES = 1 << 20  # kernel pipe buffer asked for (Linux default max); messages in it survive a kill -9
_PACKAGE_ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class RecorderStatus:
    """A snapshot for diagnostics (its fields, in this order, are the node's `recorder.*` keys).
    `path` is the recording folder; `dropped` counts every message handed to write() that is not
    on disk (queue full, wrong type, lost to a write error)."""

    state: str  # "recording" | "stopped" | "error"
    path: str
    files: int
    bytes: int  # written
    messages: int
    dropped: int
    error: str | None


def serialize_exact(msg: Any) -> bytes:
    """CDR bytes of an rclpy message, cut to their exact length (see cdr_size). Use these to
    publish (`publisher.publish(data)`) and record the same payload without serializing twice."""
    from rclpy.serialization import serialize_message

    type_name = _type_name(msg.__class__)
    data = serialize_message(msg)
    return cdr_size.trim(type_name, msg, data) if type_name else data


@functools.lru_cache(maxsize=256)
def _type_name(cls: type) -> str | None:
    """'sensor_msgs/msg/JointState' from an rclpy message class, else None."""
    module = cls.__module__.split(".")
    return f"{module[0]}/msg/{cls.__name__}" if len(module) >= 2 and module[1] == "msg" else None


class RecordDirError(ValueError):
    """A recording folder that cannot be written; the message names it and says why."""


def writable_folder(text: str) -> Path:
    """The folder `text` names (`~` expanded), made if it does not exist, and shown to be writable
    by creating and removing a probe file in it. RecordDirError with the reason otherwise (an empty
    name, an unknown ~user, a name too long, a regular file or device, a read-only or virtual file
    system such as /proc); nothing else escapes."""
    if not text:
        raise RecordDirError("the recording folder is empty")
    try:
        folder = Path(text).expanduser()
        if folder.exists() and not folder.is_dir():
            raise RecordDirError(f"{text}: not a folder")
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".tyre_node_probe_", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except RecordDirError:
        raise
    except (OSError, RuntimeError, ValueError) as exc:  # RuntimeError: expanduser of an unknown ~user
        why = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        raise RecordDirError(f"{text}: cannot be written: {why}") from None
    return folder


def unused_path(path: Path) -> Path:
    """`path`, else `path-1`, `path-2`, ...: the first that does not exist (a recording's folder)."""
    candidate, n = path, 1
    while candidate.exists():
        candidate, n = path.with_name(f"{path.name}-{n}"), n + 1
    return candidate


class Recorder:
    """Records messages of registered topics into a rosbag2-style MCAP folder.

    Thread-safe for any number of callers of `write()`; `add_topic()`, `start()` and `close()`
    come from the owner. A message object passed to `write()` must not be modified afterwards:
    it is serialized later, on the feeder thread.
    """

    def __init__(self, cfg: RecorderConfig, provenance: dict[str, str],
                 attachments: dict[str, bytes] | None = None) -> None:
        self.cfg = cfg
        self.provenance = {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True)
                           for k, v in provenance.items()}
        self.attachments = dict(attachments or {})
        for name, data in self.attachments.items():
            if not isinstance(data, (bytes, bytearray)):
                raise TypeError(f"attachment {name!r} must be bytes")
        self._topics: dict[str, frames.Topic] = {}
        self._topics_lock = threading.Lock()
        self._control: list[bytes] = []  # topic frames not yet sent, in declaration order
        self._queue: collections.deque = collections.deque()
        self._queue_size = cfg.queue_size
        self._drop_lock = threading.Lock()
        self._dropped = 0
        self._writer_status: dict[str, Any] = {}
        self._folder: Path | None = None
        self._state = "stopped"
        self._error: str | None = None
        self._warnings: collections.deque[str] = collections.deque(maxlen=20)
        self._closing = threading.Event()
        self._proc: subprocess.Popen | None = None
        self._frames_fd = -1
        self._feeder: threading.Thread | None = None
        self._status_reader: threading.Thread | None = None

    # ----------------------------------------------------------------- owner API
    def add_topic(self, topic: str, type_name: str, qos_yaml: str | None = None) -> None:
        """Declare a topic (before or after start). Raises UnknownMessageType for a type with no
        .msg definition, ValueError for a topic re-declared with another type."""
        full = schema.normalize_type_name(type_name)
        definition, type_hash = schema.message_definition(full), schema.type_hash(full)
        with self._topics_lock:
            existing = self._topics.get(topic)
            if existing:
                if existing.type_name != full:
                    raise ValueError(f"topic {topic} already recorded as {existing.type_name}, not {full}")
                return
            if len(self._topics) >= frames.MAX_TOPICS:
                raise ValueError(f"at most {frames.MAX_TOPICS} topics per recording")
            entry = frames.Topic(len(self._topics), topic, full,
                                 default_qos_yaml() if qos_yaml is None else qos_yaml, definition, type_hash)
            self._control.append(frames.encode_topic(entry))
            self._topics[topic] = entry

    def start(self) -> None:
        """Create the recording folder, start the writer process and the feeder thread.
        An I/O error here does not raise: the state becomes "error" (see status()), and the
        writer keeps retrying every flush period."""
        if self._proc is not None or self._state != "stopped":
            raise RuntimeError("recorder already started")
        self._state = "recording"
        try:
            self._folder = unused_path(self.cfg.directory / _dt.datetime.now().strftime("%Y%m%d-%H%M%S"))
            self._folder.mkdir(parents=True)
        except OSError as exc:  # e.g. ENAMETOOLONG from the name check itself
            if self._folder is None:
                self._folder = self.cfg.directory
            self._set_error(f"cannot write {self._folder}: {exc.strerror or exc} (recording paused, retried "
                            f"every {self.cfg.flush_period_s:g} s; messages meanwhile are dropped)")
        try:
            self._spawn_writer()
        except OSError as exc:
            self._set_error(f"cannot start the writer process: {exc}")
            return
        self._feeder = threading.Thread(target=self._feed, name="tyre_node-recorder-feeder", daemon=True)
        self._status_reader = threading.Thread(target=self._read_status, name="tyre_node-recorder-status",
                                               daemon=True)
        self._feeder.start()
        self._status_reader.start()

    def write(self, topic: str, msg: Any, log_time_ns: int) -> bool:
        """Enqueue one message (rclpy object or CDR bytes), published at `log_time_ns` too. Never
        blocks, never raises: returns False when the message is dropped (queue full, not recording)."""
        try:
            queue = self._queue
            if self._state != "recording" or len(queue) >= self._queue_size:
                self._count_drop()
                return False
            entry = self._topics.get(topic) if msg.__class__ is bytes else None
            if entry is not None and log_time_ns.__class__ is int:
                # the common case, CDR bytes on a declared topic: framed here at once, so that the
                # feeder thread (which competes with the caller for the GIL) only joins and writes
                queue.append(frames.message_header(entry.topic_id, log_time_ns, log_time_ns, len(msg)) + msg)
            else:
                queue.append((topic, msg, log_time_ns))
            return True
        except Exception:  # noqa: BLE001 - the caller's force path must never see an exception
            self._count_drop()
            return False

    def status(self) -> RecorderStatus:
        """Current counts (the writer reports them once per flush period); cheap, any thread."""
        writer = self._writer_status
        return RecorderStatus(
            path=str(self._folder) if self._folder else "", files=int(writer.get("files", 0)),
            bytes=int(writer.get("bytes", 0)), messages=int(writer.get("messages", 0)),
            dropped=self._dropped + int(writer.get("lost", 0)), error=self._error, state=self._state)

    def warnings(self) -> list[str]:
        """Recent non-fatal problems (unserializable message, unknown topic, resumed after a write
        error), newest last."""
        return list(self._warnings)

    def close(self, timeout_s: float | None = None) -> RecorderStatus:
        """Hand the queue to the writer, let it finish the current file and write metadata.yaml,
        and wait for it. After timeout_s the writer is killed (its file stays repairable)."""
        if self._proc is None:
            if self._state == "recording":
                self._state = "stopped"
            return self.status()
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        self._closing.set()
        proc, feeder, status_reader = self._proc, self._feeder, self._status_reader
        if feeder is not None:  # (None only if close() races start())
            feeder.join(_remaining(deadline))
        try:
            proc.wait(_remaining(deadline))
        except subprocess.TimeoutExpired:
            proc.kill()  # unblocks a feeder stuck on a full pipe (EPIPE)
            proc.wait()
        for thread in (feeder, status_reader):
            if thread is not None:
                thread.join()
        if self._state == "recording":
            self._state = "stopped"
        return self.status()

    @property
    def writer_pid(self) -> int | None:
        """Process id of the writer process (None before start)."""
        return self._proc.pid if self._proc is not None else None

    # ------------------------------------------------------------- writer process
    def _spawn_writer(self) -> None:
        frames_r, frames_w = os.pipe()
        status_r, status_w = os.pipe()
        with contextlib.suppress(OSError):  # a smaller pipe only means an earlier backpressure
            fcntl.fcntl(frames_w, fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
        env = dict(os.environ)
        env["PYTHONPATH"] = str(_PACKAGE_ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        # The writer ignores the stop signals (writer_process.STOP_SIGNALS), but only once its main()
        # runs: a Ctrl-C to the process group during its start-up (imports take seconds on a loaded
        # machine) killed it before, leaving an empty bag folder. So it starts with them blocked
        # (the signal mask of the spawning thread is inherited across fork and exec), and unblocks
        # them once they are ignored.
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            self._proc = subprocess.Popen(  # noqa: S603 — our own interpreter and module, no shell
                [sys.executable, "-m", "tyre_node.bag.writer_process", str(frames_r), str(status_w)],
                pass_fds=(frames_r, status_w), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, env=env)
        except BaseException:
            for fd in (frames_r, frames_w, status_r, status_w):
                os.close(fd)
            raise
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        os.close(frames_r)  # the writer's copies only: its end of file is our exit, ours its stop
        os.close(status_w)
        self._frames_fd, self._status_fd = frames_w, status_r
        config = {**dataclasses.asdict(self.cfg), "directory": str(self._folder), "provenance": self.provenance,
                  "attachments": {name: base64.b64encode(data).decode("ascii")
                                  for name, data in self.attachments.items()}}
        with self._topics_lock:
            self._control.insert(0, frames.encode_json(frames.CONFIG, config))

    def _read_status(self) -> None:
        """Status lines from the writer until it exits (blocking reads: no GIL held meanwhile)."""
        pending = b""
        while True:
            try:
                chunk = os.read(self._status_fd, 1 << 16)
            except OSError:
                chunk = b""
            if not chunk:
                break
            *lines, pending = (pending + chunk).split(b"\n")
            for line in lines:
                self._apply_status(line)
        os.close(self._status_fd)
        code = self._proc.wait() if self._proc is not None else None  # (started after the process)
        if not self._closing.is_set() or code not in (0, 1):
            self._set_error(f"the writer process exited unexpectedly (exit code {code})")

    def _apply_status(self, line: bytes) -> None:
        try:
            status = json.loads(line)
            state, error = str(status["state"]), status.get("error")
        except (ValueError, KeyError, TypeError):
            self._warnings.append(f"unreadable status line from the writer: {line[:80]!r}")
            return
        self._writer_status = status
        self._warnings.extend(str(w) for w in status.get("warnings") or ())
        self._error = None if error is None else str(error)
        if self._state != "stopped":
            self._state = state

    def _set_error(self, message: str) -> None:
        self._error = message
        self._state = "error"

    # ------------------------------------------------------------- feeder thread
    def _feed(self) -> None:
        queue, popleft = self._queue, self._queue.popleft
        while True:
            out = self._take_control()
            size, encoded = 0, 0
            while queue and encoded < _BATCH_MESSAGES and size < _BATCH_BYTES:
                added = self._encode(popleft(), out)
                size += added
                encoded += added > 0
            if out:
                if not self._send(out):
                    self._discard(encoded)
                    break
            elif self._closing.is_set() and not queue:
                break
            else:
                time.sleep(_IDLE_SLEEP_S)
        os.close(self._frames_fd)  # the writer's end of file: it finishes and exits
        while not self._closing.is_set():  # writer gone: what still arrives is counted, not kept
            self._discard(0)
            time.sleep(_IDLE_SLEEP_S * 10)
        self._discard(0)

    def _take_control(self) -> list[bytes]:
        if not self._control:
            return []
        with self._topics_lock:
            taken, self._control = self._control, []
        return taken

    def _encode(self, item: Any, out: list[bytes]) -> int:
        """Append one message's frame to out; its size in bytes (0 if dropped)."""
        if item.__class__ is bytes:  # framed by write()
            if self._control:
                out.extend(self._take_control())
            out.append(item)
            return len(item)
        topic_name, msg, log_time_ns = item
        topic = self._topics.get(topic_name) or self._topic_for(topic_name, msg)
        if topic is None:
            return 0
        data: bytes | None
        if msg.__class__ is bytes:
            data = msg
        elif isinstance(msg, (bytearray, memoryview)):
            data = bytes(msg)
        else:
            data = self._serialized(topic, msg)
            if data is None:
                return 0
        if self._control:  # a topic declared while this batch was taken: its frame goes first
            out.extend(self._take_control())
        try:
            log_time_ns = int(log_time_ns)
            header = frames.message_header(topic.topic_id, log_time_ns, log_time_ns, len(data))
        except (TypeError, ValueError, OverflowError) as exc:
            self._count_drop()
            self._warnings.append(f"dropped message on {topic_name}: bad time: {exc}")
            return 0
        out.append(header)
        out.append(data)
        return len(data) + len(header)

    def _serialized(self, topic: frames.Topic, msg: Any) -> bytes | None:
        if _type_name(msg.__class__) != topic.type_name:
            self._count_drop()
            self._warnings.append(f"dropped {msg.__class__.__name__} on {topic.name}: "
                                  f"the topic records {topic.type_name}")
            return None
        try:
            return serialize_exact(msg)
        except Exception as exc:  # noqa: BLE001 - a bad message is dropped, the recording goes on
            self._count_drop()
            self._warnings.append(f"cannot serialize message on {topic.name}: {exc}")
            return None

    def _send(self, out: list[bytes]) -> bool:
        """Write frames to the pipe (blocking: this is where a slow writer holds the feeder back,
        and the deque, not the caller, absorbs it). False once the writer is gone."""
        view = memoryview(b"".join(out))
        try:
            while view:
                view = view[os.write(self._frames_fd, view):]
        except OSError as exc:  # EPIPE: the writer died
            self._set_error(f"the writer process is gone: {exc.strerror or exc}")
            return False
        return True

    def _discard(self, already_popped: int) -> None:
        dropped = already_popped
        while self._queue:
            try:
                self._queue.popleft()
            except IndexError:
                break
            dropped += 1
        with self._drop_lock:
            self._dropped += dropped

    def _topic_for(self, topic_name: str, msg: Any) -> frames.Topic | None:
        type_name = _type_name(msg.__class__)
        try:
            if type_name is None:
                raise LookupError("raw bytes on a topic never declared with add_topic()")
            self.add_topic(topic_name, type_name)
        except (LookupError, ValueError) as exc:
            self._count_drop()
            self._warnings.append(f"dropped message on {topic_name}: {exc}")
            return None
        return self._topics[topic_name]

    def _count_drop(self) -> None:
        with self._drop_lock:
            self._dropped += 1


def _remaining(deadline: float | None) -> float | None:
    return None if deadline is None else max(0.0, deadline - time.monotonic())

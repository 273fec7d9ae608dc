"""Binary frames between the recorder (node process) and its writer process.

Every frame is `kind: u8, length: u32 (payload bytes)` then the payload, little endian:

- CONFIG:  UTF-8 JSON (the RecorderConfig, provenance, attachments as base64), the first frame
- TOPIC:   topic id u16, UTF-8 JSON (name, type, qos, definition, hash)
- MESSAGE: topic id u16, log time i64, publish time i64, CDR bytes

Why not pickle: unpickling runs code chosen by whoever wrote the stream; these frames carry only
numbers, JSON text and opaque payload bytes. The reader treats the stream as untrusted: lengths
are bounded and a malformed frame stops the parsing (everything before it is kept).
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import Callable

CONFIG, TOPIC, MESSAGE = 1, 4, 5
HEADER = struct.Struct("<BI")
MESSAGE_HEADER = struct.Struct("<BIHqq")  # the frame header and the message fields, packed at once
_MESSAGE_FIELDS = MESSAGE_HEADER.size - HEADER.size
_TOPIC_ID = struct.Struct("<H")
MAX_PAYLOAD = 1 << 30  # no message of ours comes near 1 GiB; refuse absurd lengths
MAX_TOPICS = 1 << 16


@dataclass(frozen=True, slots=True)
class Topic:
    """A recorded topic, as the recorder declares it and the writer process registers it: the
    one record of a topic on both sides of the pipe (`topic_id` numbers its MESSAGE frames)."""
    topic_id: int
    name: str
    type_name: str
    qos_yaml: str
    definition: str
    type_hash: str


def encode(kind: int, payload: bytes) -> bytes:
    return HEADER.pack(kind, len(payload)) + payload


def encode_json(kind: int, data: dict, topic_id: int | None = None) -> bytes:
    text = json.dumps(data, sort_keys=True).encode("utf-8")
    return encode(kind, text if topic_id is None else _TOPIC_ID.pack(topic_id) + text)


def encode_topic(topic: Topic) -> bytes:
    """The TOPIC frame that declares `topic` to the writer process."""
    return encode_json(TOPIC, {"name": topic.name, "type": topic.type_name, "qos": topic.qos_yaml,
                               "definition": topic.definition, "hash": topic.type_hash}, topic.topic_id)


def decode_topic(payload: bytes) -> Topic:
    """The Topic of a TOPIC frame's payload; ValueError, KeyError, TypeError or struct.error
    when it is malformed."""
    (topic_id,) = _TOPIC_ID.unpack_from(payload)
    data = json.loads(payload[_TOPIC_ID.size:].decode("utf-8"))
    return Topic(topic_id, str(data["name"]), str(data["type"]), str(data["qos"]),
                 str(data["definition"]), str(data["hash"]))


def message_header(topic_id: int, log_time_ns: int, publish_time_ns: int, size: int) -> bytes:
    """The 23 bytes that precede a message's CDR payload."""
    return MESSAGE_HEADER.pack(MESSAGE, _MESSAGE_FIELDS + size, topic_id, log_time_ns, publish_time_ns)


def first_frame(buffer: bytes) -> tuple[int | None, bytes, int]:
    """(kind, payload, end offset) of the first complete frame, or (None, b"", 0)."""
    if len(buffer) < HEADER.size:
        return None, b"", 0
    kind, length = HEADER.unpack_from(buffer)
    if length > MAX_PAYLOAD:
        raise ValueError(f"frame of {length} bytes refused")
    end = HEADER.size + length
    if len(buffer) < end:
        return None, b"", 0
    return kind, buffer[HEADER.size:end], end


class Parser:
    """Incremental parser: feed() any piece of the stream; complete frames go to the callbacks
    `declare(topic_id, Topic)` and `add(topic_id, log_time_ns, publish_time_ns, data)`."""

    def __init__(self, declare: Callable, add: Callable) -> None:
        self._declare = declare
        self._add = add
        self._buffer = b""
        self.error: str | None = None  # set when the stream was malformed; the rest is ignored

    @property
    def leftover(self) -> int:
        return len(self._buffer)

    def feed(self, chunk: bytes) -> None:
        if self.error is not None or not chunk and not self._buffer:
            return
        buffer = self._buffer + chunk if self._buffer else chunk
        pos, size, add = 0, len(buffer), self._add
        unpack_message, unpack_header = MESSAGE_HEADER.unpack_from, HEADER.unpack_from
        message_size, header_size = MESSAGE_HEADER.size, HEADER.size
        while size - pos >= header_size:
            if size - pos >= message_size:
                kind, length, topic_id, log_time, publish_time = unpack_message(buffer, pos)
            else:
                kind, length = unpack_header(buffer, pos)
            end = pos + header_size + length
            if length > MAX_PAYLOAD:
                self._stop(f"frame of {length} bytes refused")
                return
            if end > size:
                break
            if kind == MESSAGE and length >= _MESSAGE_FIELDS:
                add(topic_id, log_time, publish_time, buffer[pos + message_size:end])
            elif kind == TOPIC:
                try:
                    topic = decode_topic(buffer[pos + header_size:end])
                except (ValueError, KeyError, TypeError, struct.error) as exc:
                    self._stop(f"malformed topic frame: {exc}")
                    return
                self._declare(topic.topic_id, topic)
            else:
                self._stop(f"unexpected frame kind {kind}")
                return
            pos = end
        self._buffer = buffer[pos:]

    def _stop(self, reason: str) -> None:
        self.error = reason
        self._buffer = b""

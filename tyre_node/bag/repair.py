"""Rewrite an MCAP file cut short (no summary, partial last record) as a complete, indexed one.

Every record up to the last complete one is kept: header, schemas, channels, messages (same log
and publish times, sequence numbers and payload bytes), metadata records and attachments. The
rewrite goes to a temporary file that replaces the target only when finished. For a recording
folder, each unfinished file is repaired and a missing metadata.yaml is rebuilt from the files.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from tyre_node.bag import metadata_yaml
from tyre_node.bag.reader import RECORD_SIZE_LIMIT, BagReader, resolve_files
from tyre_node.contract import PROVENANCE_RECORD
from tyre_node.files import fsync_folder

BACKUP_SUFFIX = ".truncated"


@dataclass(frozen=True)
class RepairResult:
    source: Path
    output: Path | None  # None when the file was already complete
    messages: int
    stopped_at: str | None  # why reading stopped early (the truncation), None if complete


def repair_file(source: Path, output: Path | None = None, keep_backup: bool = True) -> RepairResult:
    """Rewrite `source` completely. Without `output` the file is replaced in place (the original
    kept as `<file>.truncated` unless keep_backup is False). A complete file is left alone."""
    source = Path(source)
    if output is None and (reader := BagReader(source)).reports[0].closed_cleanly:
        return RepairResult(source, None, reader.message_count, None)
    target = Path(output) if output is not None else source
    tmp = target.with_name(target.name + ".repair-tmp")
    try:
        with open(source, "rb") as stream, open(tmp, "wb") as out:
            messages, stopped_at = _copy_complete_records(stream, out)
            out.flush()
            os.fsync(out.fileno())
        if output is None and keep_backup:
            os.replace(source, source.with_name(source.name + BACKUP_SUFFIX))
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_folder(target.parent)
    return RepairResult(source, target, messages, stopped_at)


def _copy_complete_records(stream: IO[bytes], out: IO[bytes]) -> tuple[int, str | None]:
    writer: Writer | None = None
    pending_header = Header(profile="", library="")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    messages = 0
    stopped_at: str | None = None

    def ensure_writer() -> Writer:
        nonlocal writer
        if writer is None:
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start(profile=pending_header.profile, library=pending_header.library)
        return writer

    try:
        for record in StreamReader(stream, record_size_limit=RECORD_SIZE_LIMIT).records:
            if isinstance(record, Header):
                pending_header = record
                ensure_writer()
            elif isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = ensure_writer().register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channel_ids:
                channel_ids[record.id] = ensure_writer().register_channel(
                    record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0),
                    dict(record.metadata))
            elif isinstance(record, Message) and record.channel_id in channel_ids:
                ensure_writer().add_message(channel_ids[record.channel_id], record.log_time, record.data,
                                            record.publish_time, record.sequence)
                messages += 1
            elif isinstance(record, Metadata):
                ensure_writer().add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Attachment):
                ensure_writer().add_attachment(record.create_time, record.log_time, record.name,
                                               record.media_type, record.data)
            elif isinstance(record, Footer):
                break
    except (McapError, ValueError, EOFError, OSError, KeyError, MemoryError, struct.error) as exc:
        stopped_at = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    ensure_writer().finish()
    return messages, stopped_at


def repair(path: str | Path, output: str | Path | None = None) -> list[RepairResult]:
    """Repair a file, or every unfinished file of a folder (and its metadata.yaml).
    `output` is allowed for a single file only."""
    path = Path(path)
    if path.is_file():
        return [repair_file(path, Path(output) if output else None)]
    if output is not None:
        raise ValueError("-o/--output is for a single file; a folder is repaired in place")
    files, _ = resolve_files(path)
    results = [repair_file(f) for f in files]
    if metadata_yaml.read(path) is None:
        rebuild_metadata_yaml(path)
    return results


def rebuild_metadata_yaml(folder: Path) -> Path:
    """metadata.yaml from the (complete) files of a folder."""
    reader = BagReader(folder)
    files = [metadata_yaml.FileInfo(r.path.name, r.start_ns or 0,
                                    (r.end_ns or 0) - (r.start_ns or 0), r.messages)
             for r in reader.reports]
    custom = reader.metadata_records.get(PROVENANCE_RECORD, {})
    return metadata_yaml.write(folder, metadata_yaml.BagMetadata(files, list(reader.topics.values()), dict(custom)))

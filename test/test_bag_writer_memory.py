"""The writer process keeps its chunk indexes compact (`writer_process.CompactChunkIndexes`): the
file is byte for byte what the stock mcap Writer writes, and the memory per chunk is a fraction of
the stock ChunkIndex objects' (these grew the writer by about 0.3 MB per minute in the soak)."""
from __future__ import annotations

import io
import tracemalloc

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from tyre_node.bag.writer_process import CompactChunkIndexes, compact_chunk_indexes

CHANNELS = 22  # as a 4-wheel recording: 5 topics per wheel, /diagnostics, /parameter_events


def _write(chunks: int, compact: bool) -> tuple[io.BytesIO, Writer]:
    stream = io.BytesIO()
    writer = Writer(stream, chunk_size=1 << 20, compression=CompressionType.NONE)
    if compact:
        assert compact_chunk_indexes(writer)
    writer.start(profile="ros2", library="test")
    schema = writer.register_schema("std_msgs/msg/Empty", "ros2msg", b"")
    channels = [writer.register_channel(f"/t{i}", "cdr", schema) for i in range(CHANNELS)]
    t = 1_000_000_000
    for _ in range(chunks):
        for channel in channels:
            t += 1000
            writer.add_message(channel, log_time=t, data=b"\x00\x01\x00\x00" + t.to_bytes(8, "little"),
                               publish_time=t)
        writer.flush()  # one chunk per flush, as the writer process does
    return stream, writer


def test_compact_chunk_indexes_write_the_same_file():
    stock_stream, stock_writer = _write(50, compact=False)
    compact_stream, compact_writer = _write(50, compact=True)
    stock_writer.finish()   # the summary is written from the chunk indexes
    compact_writer.finish()
    assert compact_stream.getvalue() == stock_stream.getvalue()
    summary = make_reader(io.BytesIO(compact_stream.getvalue())).get_summary()
    assert len(summary.chunk_indexes) == 50
    assert sum(1 for _ in make_reader(io.BytesIO(compact_stream.getvalue())).iter_messages()) == 50 * CHANNELS


def test_an_empty_recording_finishes_the_same():
    stock_stream, stock_writer = _write(0, compact=False)
    compact_stream, compact_writer = _write(0, compact=True)
    stock_writer.finish()
    compact_writer.finish()
    assert compact_stream.getvalue() == stock_stream.getvalue()


def _index_bytes(compact: bool, chunks: int) -> int:
    """Memory the writer's chunk indexes hold after `chunks` chunks (tracemalloc, Python heap)."""
    stream = io.BytesIO()
    writer = Writer(stream, chunk_size=1 << 20, compression=CompressionType.NONE)
    if compact:
        compact_chunk_indexes(writer)
    writer.start(profile="ros2", library="test")
    schema = writer.register_schema("std_msgs/msg/Empty", "ros2msg", b"")
    channels = [writer.register_channel(f"/t{i}", "cdr", schema) for i in range(CHANNELS)]
    indexes = writer._Writer__chunk_indices
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        t = 0
        for _ in range(chunks):
            for channel in channels:
                t += 1
                writer.add_message(channel, log_time=t, data=b"x", publish_time=t)
            writer._Writer__finalize_chunk()
            stream.seek(0)
            stream.truncate()  # the file's bytes are not the point here
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    assert len(indexes) == chunks
    return sum(stat.size_diff for stat in after.compare_to(before, "filename"))


def test_compact_chunk_indexes_hold_a_fraction_of_the_memory():
    chunks = 1000  # about 8 minutes of a 0.5 s flush period
    stock = _index_bytes(False, chunks)
    compact = _index_bytes(True, chunks)
    assert stock > 1000 * chunks            # the stock objects: > 1 KB per chunk
    assert compact < 400 * chunks           # the records: ~300 B per chunk
    assert compact < stock / 4


def test_an_unknown_writer_layout_is_left_alone():
    writer = Writer(io.BytesIO())
    writer._Writer__chunk_indices.append(object())  # not the empty list of a fresh 1.6 Writer
    assert not compact_chunk_indexes(writer)
    assert not isinstance(writer._Writer__chunk_indices, CompactChunkIndexes)

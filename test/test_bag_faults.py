"""Crash safety and faults: truncated files, repair, a slow writer, unwritable folders, a full
disk (RLIMIT_FSIZE in a child process) and kill -9 of a real recording process."""
from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from geometry_msgs.msg import WrenchStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from tyre_node.bag.metadata_yaml import read as metadata_yaml_read
from tyre_node.bag.reader import BagReader
from tyre_node.bag.recorder import Recorder, RecorderConfig, serialize_exact
from tyre_node.bag.repair import repair

T0 = 1_700_000_000_000_000_000
REPO = Path(__file__).resolve().parents[1]


def _wrench(i: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.frame_id = "fl"
    msg.wrench.force.x = float(i)
    return msg


def _record_many(directory: Path, n: int, chunk_size: int = 8 * 1024) -> Path:
    rec = Recorder(RecorderConfig(directory, chunk_size=chunk_size), {"k": "v"}, {"a.txt": b"hello"})
    rec.start()
    for i in range(n):
        rec.write("/vehicle/wheels/fl/force/pacejka", _wrench(i), T0 + i * 1000)
    return Path(rec.close().path) / "tyre_node_0.mcap"


def test_truncated_file_is_read_up_to_the_last_complete_chunk(tmp_path):
    full = _record_many(tmp_path / "rec", 5000)
    data = full.read_bytes()
    with open(full, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) > 5
    for cut_chunk in (1, len(chunks) // 2, len(chunks) - 1):
        chunk = chunks[cut_chunk]
        cut = chunk.chunk_start_offset + chunk.chunk_length // 2  # in the middle of a chunk
        truncated = tmp_path / f"cut_{cut_chunk}.mcap"
        truncated.write_bytes(data[:cut])
        reader = BagReader(truncated)
        assert not reader.closed_cleanly and "truncated" in reader.reports[0].error
        values = [m.msg.wrench.force.x for m in reader.messages()]
        # every message of the chunks before the cut, in order; nothing from the torn chunk
        expected = sum(_chunk_message_count(full, c) for c in chunks[:cut_chunk])
        assert values == [float(i) for i in range(expected)]
        assert reader.provenance == {"k": "v"} and reader.attachments == {"a.txt": b"hello"}


def _chunk_message_count(path: Path, chunk_index) -> int:
    # log times are T0 + i * 1000, one message each, so a chunk's time range gives its count
    return (chunk_index.message_end_time - chunk_index.message_start_time) // 1000 + 1


def test_repair_rewrites_a_truncated_file_as_a_complete_one(tmp_path):
    full = _record_many(tmp_path / "rec", 3000)
    data = full.read_bytes()
    truncated = tmp_path / "t.mcap"
    truncated.write_bytes(data[: len(data) * 2 // 3])
    recovered = [m.msg.wrench.force.x for m in BagReader(truncated).messages()]
    assert 0 < len(recovered) < 3000
    fixed = tmp_path / "fixed.mcap"
    [result] = repair(truncated, fixed)
    assert result.messages == len(recovered) and result.stopped_at
    reader = BagReader(fixed)
    assert reader.closed_cleanly
    assert [m.msg.wrench.force.x for m in reader.messages()] == recovered
    assert reader.provenance == {"k": "v"} and reader.attachments == {"a.txt": b"hello"}
    with open(fixed, "rb") as f:  # the mcap library sees a summary and the same messages
        mcap = make_reader(f, decoder_factories=[DecoderFactory()])
        assert mcap.get_summary().statistics.message_count == len(recovered)
        assert [d.wrench.force.x for *_, d in mcap.iter_decoded_messages()] == recovered


def test_stopped_writer_never_blocks_write_and_counts_drops(tmp_path):
    """The writer process is stopped (SIGSTOP): the pipe fills, the feeder blocks on it, the deque
    fills. write() must still return for every call (a watchdog resumes the writer after 30 s and
    fails the test if it had to), and what does not fit is dropped and counted."""
    rec = Recorder(RecorderConfig(tmp_path, queue_size=50), {})
    rec.add_topic("/big", "sensor_msgs/msg/JointState")
    rec.start()
    os.kill(rec.writer_pid, signal.SIGSTOP)
    watchdog_fired = threading.Event()

    def watchdog() -> None:
        if not calls_done.wait(30.0):
            watchdog_fired.set()
            os.kill(rec.writer_pid, signal.SIGCONT)

    calls_done = threading.Event()
    threading.Thread(target=watchdog, daemon=True).start()
    big = JointState(position=[float(i) for i in range(20_000)])  # 160 kB: 1 MiB of pipe holds ~6
    accepted = sum(rec.write("/big", big, T0 + i) for i in range(2000))
    calls_done.set()
    status = rec.status()
    assert not watchdog_fired.is_set(), "write() waited for the stopped writer"
    assert status.dropped == 2000 - accepted and 50 <= accepted < 200, (accepted, status)
    os.kill(rec.writer_pid, signal.SIGCONT)
    final = rec.close()
    assert final.messages == accepted == BagReader(final.path).message_count
    assert final.dropped + final.messages == 2000


def test_unwritable_folder_sets_error_state_and_write_touches_nothing(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    rec = Recorder(RecorderConfig(blocker / "bags", flush_period_s=0.05), {})
    rec.start()
    status = rec.status()
    assert status.state == "error" and "cannot write" in status.error and "Not a directory" in status.error
    results = [rec.write("/x", _wrench(i), T0 + i) for i in range(10_000)]
    # nothing was queued: the calls were a state check and a counted drop, no file, no pipe
    assert not any(results) and len(rec._queue) == 0 and rec.status().dropped == 10_000
    time.sleep(0.2)  # a few retry periods: the writer keeps trying, the folder stays unwritable
    final = rec.close()
    assert final.state == "error" and "Not a directory" in final.error
    assert final.dropped == 10_000 and final.messages == 0 and final.files == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores folder permissions")
def test_read_only_folder_sets_error_state(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    rec = Recorder(RecorderConfig(locked), {})
    rec.start()
    assert rec.status().state == "error" and "Permission denied" in rec.status().error
    rec.close()


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


# small_tmpfs: the real 2 MiB file system fixture lives in conftest.py


def _wait_for_state(rec: Recorder, state: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if rec.status().state == state:
            return True
        time.sleep(0.01)
    return False


def test_disk_full_pauses_with_error_then_resumes_in_a_new_file(small_tmpfs):
    filler = small_tmpfs / "filler.bin"
    filler.write_bytes(b"\0" * (1536 * 1024))  # leaves ~0.5 MiB for the recording
    rec = Recorder(RecorderConfig(small_tmpfs / "bags", flush_period_s=0.05, compression="none",
                                  chunk_size=16 * 1024), {"k": "v"}, {"big.tir": b"x" * 20_000})
    # the 20 kB attachment is written past the stream buffer: a retry on a full disk fails inside
    # the header, and that half file must go, or the name of the next one stays taken
    rec.add_topic("/w", "geometry_msgs/msg/WrenchStamped")
    rec.start()
    calls, accepted, i = 0, [], 0
    deadline = time.monotonic() + 20
    while rec.status().state == "recording" and time.monotonic() < deadline:
        for _ in range(100):
            if rec.write("/w", serialize_exact(_wrench(i)), T0 + i * 1000):
                accepted.append(i)
            calls, i = calls + 1, i + 1
        time.sleep(0.001)
    status = rec.status()
    assert status.state == "error", status
    assert "No space left" in status.error and "tyre_node_0.mcap" in status.error and "retried" in status.error
    # paused: writes are refused and counted, the writer retries in the background (disk still full)
    assert not any(rec.write("/w", serialize_exact(_wrench(0)), T0) for _ in range(1000))
    calls += 1000
    time.sleep(0.3)
    assert rec.status().state == "error"
    filler.unlink()  # space returns
    assert _wait_for_state(rec, "recording", 10.0), rec.status()
    assert rec.status().error is None
    after = list(range(10**6, 10**6 + 2000))
    for k in after:
        assert rec.write("/w", serialize_exact(_wrench(k)), T0 + k * 1000)
        calls += 1
        if k % 100 == 0:
            time.sleep(0.002)  # the 0.5 MiB left must not fill up again
    final = rec.close()
    assert final.state == "stopped" and final.error is None, final
    assert any("resumed in tyre_node_1.mcap" in w for w in rec.warnings()), rec.warnings()
    folder = Path(final.path)
    assert sorted(p.name for p in folder.glob("*.mcap")) == ["tyre_node_0.mcap", "tyre_node_1.mcap"]
    reader = BagReader(folder)
    first, second = reader.reports
    # the file cut by the error is repaired in place once space returns, so the bag reads whole
    assert first.closed_cleanly and second.closed_cleanly
    assert any("tyre_node_0.mcap, cut by the write error, repaired" in w for w in rec.warnings()), rec.warnings()
    values = [int(m.msg.wrench.force.x) for m in reader.messages()]
    before = [v for v in values if v < 10**6]
    assert len(before) > 1000 and before == accepted[:len(before)]  # what reached the disk, in order
    assert [v for v in values if v >= 10**6] == after  # every message after the resume
    # every call is accounted for: on disk, or dropped (refused, or lost in the torn chunk)
    assert final.messages == len(values) and final.messages + final.dropped == calls
    info = metadata_yaml_read(folder)
    assert info["relative_file_paths"] == ["tyre_node_0.mcap", "tyre_node_1.mcap"]
    assert info["message_count"] == len(values)


_KILL_CHILD = textwrap.dedent("""
    import mmap, os, struct, sys, time
    from pathlib import Path
    from sensor_msgs.msg import JointState
    from tyre_node.bag.recorder import Recorder, RecorderConfig
    out_dir, progress_path, flush = Path(sys.argv[1]), sys.argv[2], float(sys.argv[3])
    wheels = ("fl", "fr", "rl", "rr")
    rec = Recorder(RecorderConfig(out_dir, flush_period_s=flush), {"k": "v"})
    for w in wheels:
        rec.add_topic(f"/vehicle/wheels/{w}/state", "sensor_msgs/msg/JointState")
    rec.start()
    fd = os.open(progress_path, os.O_RDWR)
    progress = mmap.mmap(fd, 0)                           # survives kill -9: shared file mapping
    print(rec.status().path, rec.writer_pid, flush=True)
    period, tick, start = 0.001, 0, time.monotonic()
    while True:                                           # 4 wheels x 1 kHz until killed
        now_ns = time.time_ns()
        for k, w in enumerate(wheels):
            msg = JointState(name=["slip_ratio", "slip_angle", "vertical_load"],
                             position=[float(tick), float(k), 4000.0])
            rec.write(f"/vehicle/wheels/{w}/state", msg, now_ns)
        struct.pack_into("<q", progress, 8 * tick, now_ns)   # tick handed to the recorder at now_ns
        tick += 1
        delay = start + tick * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
""")
FLUSH_PERIOD = 0.5
TICKS_CAPACITY = 20_000


def _process_gone(pid: int) -> bool:
    """True once pid has exited (an unreaped zombie counts as exited: it holds no files)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def _record_and_kill(tmp_path: Path, whole_group: bool) -> tuple[Path, list[int], int, int]:
    """Run the 4 x 1 kHz recording child for 4 s, then SIGKILL it (and, if whole_group, its writer
    process too). Returns (folder, wall ns of each tick handed over, kill time ns, writer pid)."""
    progress = tmp_path / "progress.bin"
    progress.write_bytes(b"\0" * 8 * TICKS_CAPACITY)
    child = subprocess.Popen([sys.executable, "-c", _KILL_CHILD, str(tmp_path / "bags"), str(progress),
                              str(FLUSH_PERIOD)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=_env(), start_new_session=True)
    writer_pid = None
    try:
        line = child.stdout.readline().split()
        assert len(line) == 2, child.stderr.read()
        folder, writer_pid = Path(line[0]), int(line[1])
        time.sleep(4.0)
        kill_ns = time.time_ns()
        if whole_group:
            os.killpg(child.pid, signal.SIGKILL)
        else:
            os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
        deadline = time.monotonic() + 30  # the writer finishes what it has, then exits by itself
        while not _process_gone(writer_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _process_gone(writer_pid), "the writer process outlived its recorder by 30 s"
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        if writer_pid is not None and not _process_gone(writer_pid):
            os.kill(writer_pid, signal.SIGKILL)
    with open(progress, "rb") as f:
        handed = [t for t in struct.unpack(f"<{TICKS_CAPACITY}q", f.read()) if t]
    assert len(handed) > 2000, "child too slow to test anything"
    return folder, handed, kill_ns, writer_pid


def _share_older_than_flush(recovered, handed: list[int], kill_ns: int, label: str) -> float:
    cutoff = kill_ns - FLUSH_PERIOD * 1e9
    older = [t for t in handed if t < cutoff]
    recovered_older = [m for m in recovered if m.log_time_ns < cutoff]
    share = len(recovered_older) / (4 * len(older))
    print(f"{label}: {len(recovered_older)} of {4 * len(older)} messages older than the flush period "
          f"recovered ({share:.4%}); {len(recovered)} recovered in all, {4 * len(handed)} handed over")
    for m in recovered[:400]:  # values intact: tick number and wheel index as written
        assert m.msg.name == ["slip_ratio", "slip_angle", "vertical_load"]
        assert "fl fr rl rr".split()[int(m.msg.position[1])] in m.topic
    return share


def test_kill_9_of_the_recording_process_leaves_a_cleanly_closed_bag(tmp_path):
    """Only the recording process dies: its writer sees the end of the pipe, writes everything
    it was handed, finishes the file and metadata.yaml."""
    folder, handed, kill_ns, _ = _record_and_kill(tmp_path, whole_group=False)
    reader = BagReader(folder)
    assert reader.closed_cleanly and reader.metadata_yaml is not None, [r.error for r in reader.reports]
    recovered = list(reader.messages())
    assert _share_older_than_flush(recovered, handed, kill_ns, "kill -9 parent") >= 0.999
    # Usually all but the last few ms (what was still in the deque when the process died); how
    # many ms depends on the machine's load, so only the flush-period bound above is asserted.
    assert reader.metadata_yaml["message_count"] == len(recovered)
    with AnyReader([folder], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as any_reader:
        assert sum(1 for _ in any_reader.messages()) == len(recovered)


def test_kill_9_of_recorder_and_writer_loses_at_most_the_last_flush_period_then_repair(tmp_path):
    """Both processes die (kill of the process group): what the writer flushed is on disk."""
    folder, handed, kill_ns, _ = _record_and_kill(tmp_path, whole_group=True)
    reader = BagReader(folder)
    assert not reader.closed_cleanly and reader.metadata_yaml is None
    recovered = list(reader.messages())
    assert _share_older_than_flush(recovered, handed, kill_ns, "kill -9 both") >= 0.999

    results = repair(folder)
    assert [r.messages for r in results] == [r.messages for r in reader.reports]
    repaired = BagReader(folder)
    assert repaired.closed_cleanly and repaired.message_count == len(recovered)
    with AnyReader([folder], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as any_reader:
        assert sum(1 for _ in any_reader.messages()) == len(recovered)

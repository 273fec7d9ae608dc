"""Recorder throughput: what write() costs the caller, and messages per second to disk.

Figures (medians of 3 runs, WrenchStamped CDR payloads, zstd chunks):
- floor: the mcap library's Writer alone, add_message of ready CDR bytes into an in-memory stream,
  in this process: the writer process uses the same library, so this bounds its rate;
- recorder, CDR bytes: write() of serialized payloads; "caller CPU" is the CPU time of the
  caller's process (the write() calls plus the feeder thread that packs frames into the pipe) per
  message, i.e. what recording costs the node; end-to-end is messages / wall time from the first
  write() until close() returned (all on disk, metadata.yaml written, writer process exited);
- recorder, rclpy objects: the same, serialized by the feeder thread in the caller's process;
- rclpy serialize_message alone (the extra caller cost of handing over objects);
- exact-length cut of a JointState payload (cdr_size.trim: rosbags' generated getsize_cdr), the
  per-message cost serialize_exact adds for the node's state messages.
Goals (issue 4): caller cost well under 10 us/msg; >= 100 k msgs/s end-to-end.
"""
from __future__ import annotations

import io
import statistics
import tempfile
import time
from pathlib import Path

from tyre_node import contract

N = 200_000
RUNS = 3
TOPIC = contract.force_topic("fl", contract.PACEJKA, "/vehicle")


def _payload() -> bytes:
    from geometry_msgs.msg import WrenchStamped

    from tyre_node.bag.recorder import serialize_exact
    msg = WrenchStamped()
    msg.header.frame_id = "fl"
    return serialize_exact(msg)


def floor_mcap_writer(data: bytes, n: int) -> tuple[float, float]:
    """(msgs/s wall, CPU us per message) of the mcap Writer alone."""
    from mcap.writer import CompressionType, Writer
    writer = Writer(io.BytesIO(), compression=CompressionType.ZSTD)
    writer.start("ros2", "bench")
    channel = writer.register_channel("/w", "cdr", writer.register_schema("s", "ros2msg", b"float64 x"))
    cpu, begin = time.process_time(), time.perf_counter()
    for i in range(n):
        writer.add_message(channel, i, data, i, i)
    writer.finish()
    return n / (time.perf_counter() - begin), (time.process_time() - cpu) / n * 1e6


def recorder_run(items, n: int) -> tuple[float, float, float, int]:
    """(end-to-end msgs/s, caller CPU us/msg, writer-process CPU us/msg, dropped)."""
    import resource

    from tyre_node.bag.recorder import Recorder, RecorderConfig
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(RecorderConfig(Path(tmp), queue_size=n + 1), {"bench": "1"})
        rec.add_topic(TOPIC, "geometry_msgs/msg/WrenchStamped")
        rec.start()
        time.sleep(1.0)  # the writer process is up (its start-up is not a per-message cost)
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu, begin = time.process_time(), time.perf_counter()
        for i in range(n):
            rec.write(TOPIC, items[i % len(items)], i)
        status = rec.close()
        elapsed, cpu = time.perf_counter() - begin, time.process_time() - cpu
        after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the writer was reaped by close()
        writer_cpu = (after.ru_utime + after.ru_stime - children.ru_utime - children.ru_stime) / n * 1e6
        return status.messages / elapsed, cpu / n * 1e6, writer_cpu, status.dropped


def serialize_rate(n: int) -> float:
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import serialize_message
    msg = WrenchStamped()
    begin = time.perf_counter()
    for _ in range(n):
        serialize_message(msg)
    return n / (time.perf_counter() - begin)


def trim_cost(n: int) -> float:
    """us per cdr_size.trim of a node-sized JointState (3 names, 3 positions, empty velocity)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from tyre_node.bag import cdr_size
    msg = JointState(name=["slip_ratio", "slip_angle", "vertical_load"], position=[0.1, 0.02, 4e3])
    data = serialize_message(msg)
    cdr_size.trim("sensor_msgs/msg/JointState", msg, data)  # the per-type plan is built once
    begin = time.perf_counter()
    for _ in range(n):
        cdr_size.trim("sensor_msgs/msg/JointState", msg, data)
    return (time.perf_counter() - begin) / n * 1e6


def _median(values) -> float:
    return statistics.median(list(values))


def main() -> None:
    from geometry_msgs.msg import WrenchStamped
    data = _payload()
    objects = [WrenchStamped() for _ in range(1000)]
    floors, raws, objs = [], [], []
    for _ in range(RUNS):  # interleaved: a busy machine slows all figures of a round alike
        floors.append(floor_mcap_writer(data, N))
        raws.append(recorder_run([data], N))
        objs.append(recorder_run(objects, N // 4))
    ser = _median(serialize_rate(N // 4) for _ in range(RUNS))
    trim_us = _median(trim_cost(N // 4) for _ in range(RUNS))
    floor_rate, floor_cpu = _median(f[0] for f in floors), _median(f[1] for f in floors)
    ratio = _median(r[0] / f[0] for r, f in zip(raws, floors, strict=True))
    raw_rate, raw_cpu, raw_writer = (_median(r[k] for r in raws) for k in range(3))
    obj_rate, obj_cpu, obj_writer = (_median(r[k] for r in objs) for k in range(3))
    print(f"payload: WrenchStamped, {len(data)} B CDR; zstd chunks; {N:,} messages per run, median of {RUNS}")
    print(f"floor  mcap Writer alone (in memory)         {floor_rate:10,.0f} msgs/s  CPU {floor_cpu:5.2f} us/msg")
    print(f"recorder, CDR bytes:   caller CPU            {raw_cpu:10.2f} us/msg   goal well under 10")
    print(f"recorder, CDR bytes:   writer process CPU    {raw_writer:10.2f} us/msg   (floor {floor_cpu:.2f})")
    print(f"recorder, CDR bytes:   end-to-end -> disk    {raw_rate:10,.0f} msgs/s  ({ratio:.0%} of the floor of"
          f" the same round, drops {max(r[3] for r in raws)})  goal >= 100,000")
    print(f"recorder, rclpy objects: caller CPU          {obj_cpu:10.2f} us/msg   (serialization in the feeder)")
    print(f"recorder, rclpy objects: end-to-end -> disk  {obj_rate:10,.0f} msgs/s  (writer CPU {obj_writer:.2f} us/msg,"
          f" drops {max(r[3] for r in objs)})")
    print(f"rclpy serialize_message alone                {ser:10,.0f} msgs/s  ({1e6 / ser:.1f} us/msg)")
    print(f"cdr_size.trim of a JointState (exact length) {trim_us:10.2f} us/msg")


if __name__ == "__main__":
    main()

"""Signals to a recording node process over real DDS (issue 14, defect 7): SIGHUP (the terminal
closed), SIGTERM, SIGINT, a double SIGINT, and SIGINT / SIGHUP sent to the node's whole process
group (as a terminal does; its writer process is in that group). Each one stops the node with
exit code 0 and leaves a whole bag: every file closed cleanly (summary, footer) and metadata.yaml
written, holding every state the node answered.
"""
from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from tyre_node.bag.reader import BagReader

from testing.harness import ForceClient, NodeProcess

STATE = {"slip_ratio": 0.03, "slip_angle": 0.02, "vertical_load": 4000.0}


def _send(proc: NodeProcess, how: str) -> None:
    if how == "double SIGINT":
        os.kill(proc.pid, signal.SIGINT)
        time.sleep(0.005)
        os.kill(proc.pid, signal.SIGINT)
    elif how.startswith("group "):
        os.killpg(proc.pid, getattr(signal, how.split()[1]))
    else:
        os.kill(proc.pid, getattr(signal, how))


@pytest.mark.timeout(90)
@pytest.mark.parametrize("how", ["SIGHUP", "SIGTERM", "SIGINT", "double SIGINT", "group SIGINT", "group SIGHUP"])
def test_a_signal_stops_the_node_cleanly_with_a_whole_bag(tmp_path, how):
    bags = tmp_path / "bags"
    with NodeProcess(["-p", f"record.dir:={bags}", "-p", "record.flush_period:=0.2",
                      "-p", "fusion.method:=pacejka"]) as proc, ForceClient(wheels=("fl",)) as client:
        client.wait_for_node(proc=proc)
        for i in range(50):
            client.publish_state("fl", STATE, stamp_ns=10**9 + i * 10**6)
        client.wait_until(lambda: client.count("fl", "fused") == 50, 20, proc, "50 answers")
        _send(proc, how)
        try:
            proc.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the node did not stop within 15 s of {how}:\n{proc.log_text()[-3000:]}")
        assert proc.proc.returncode == 0, (how, proc.proc.returncode, proc.log_text()[-3000:])
    [folder] = [p for p in bags.iterdir() if p.is_dir()]
    deadline = time.monotonic() + 10  # the writer process finishes the file after the node exits
    while not (folder / "metadata.yaml").is_file() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert (folder / "metadata.yaml").is_file(), (how, sorted(p.name for p in folder.iterdir()))
    reader = BagReader(folder)
    assert reader.closed_cleanly, (how, [r.error for r in reader.reports])
    states = sum(1 for _ in reader.messages(topics=["/wheels/fl/state"], decode=False))
    assert states == 50, (how, states)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_during_the_writers_start_up_cuts_nothing(tmp_path, sig):
    """The writer process ignores the stop signals once its main() runs; one that arrives while it
    is still importing (a Ctrl-C to the process group right after the node started) killed it and
    left an empty bag folder. It starts with them blocked now."""
    from tyre_node.bag.recorder import Recorder, RecorderConfig

    recorder = Recorder(RecorderConfig(directory=tmp_path, flush_period_s=0.1), provenance={"test": "1"})
    recorder.add_topic("/t", "std_msgs/msg/String")
    recorder.start()
    os.kill(recorder.writer_pid, sig)  # at once: the writer is still starting up
    for i in range(10):
        recorder.write("/t", b"\x00\x01\x00\x00" + (5).to_bytes(4, "little") + b"msg%d\x00" % i + b"\x00" * 2,
                       time.time_ns())
    status = recorder.close(timeout_s=30)
    assert status.state == "stopped" and status.error is None, status
    [folder] = [p for p in tmp_path.iterdir() if p.is_dir()]
    reader = BagReader(folder)
    assert reader.closed_cleanly and reader.message_count == 10, [r.error for r in reader.reports]

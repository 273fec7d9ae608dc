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

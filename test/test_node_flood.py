"""Floods from one wheel against a real node over real DDS (issue 14, defects 5, 6, 7 and "Also").

- Oversized states (1e5 channels, ~2 MB) and states naming hundreds of channels on `fl` cost the
  other wheels nothing: every state of fr, rl and rr is answered, without a long gap, and the node
  counts fl's garbage as `oversized_state` / `too_many_channels` (refused before its names are
  decoded).
- Ever new unknown channel names do not grow the node's memory or its log: the remembered names
  are bounded and the warning throttled.
- A finite but absurd reference (1e300) is refused and counted (`references_absurd`); the live
  RMSE stays finite.
- A gap in a wheel's stamp sequence (states that never reached the node) shows in /diagnostics.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tyre_node.resources import package_share

from testing.harness import ForceClient, NodeProcess, diagnostics_values, run_paced

WHEELS = ("fl", "fr", "rl", "rr")
GOOD = {"slip_ratio": 0.03, "slip_angle": 0.02, "vertical_load": 4000.0}
REQUIRED = list(GOOD)


# fl's garbage from a process of its own (so that its 2 MB messages cost this process nothing):
# 10 states of 1e5 channels at once, then 290 of 200 channels, during the 3 s paced run of the other wheels
FLOOD = """
import time, rclpy
from sensor_msgs.msg import JointState
from tyre_node.cdr import joint_state_packer
from tyre_node.ros.node import reliable_qos
required = ["slip_ratio", "slip_angle", "vertical_load"]
huge = joint_state_packer(required + [f"x{k}" for k in range(100_000)])(1, 0, [0.03, 0.02, 4000.0] + [0.0] * 100_000)
many = joint_state_packer(required + [f"e{k}" for k in range(200)])(1, 0, [0.03, 0.02, 4000.0] + [0.0] * 200)
assert len(huge) > 1_000_000 and len(many) < 8192
rclpy.init()
node = rclpy.create_node("flood")
pub = node.create_publisher(JointState, "/wheels/fl/state", reliable_qos(2000))
deadline = time.monotonic() + 20
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    time.sleep(0.05)
print("ready", flush=True)
time.sleep(0.3)
for _ in range(10):   # the issue's probe: ten states of 1e5 channels at once
    pub.publish(huge)
for _ in range(290):
    pub.publish(many)
    time.sleep(0.008)
time.sleep(1.0)
node.destroy_node()
rclpy.shutdown()
"""


MODELS_DIR: list = [None]


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    MODELS_DIR[0] = models = tmp_path_factory.mktemp("models")
    with NodeProcess(["-p", "diagnostics.period:=0.25",  # the default qos.depth (100): a stall loses states
                      "-p", f"model_dirs:={models}", "-p", "fusion.method:=linear",
                      "-p", "record.enabled:=false"]) as proc:
        client = ForceClient(WHEELS, depth=2000)
        try:
            client.wait_for_node(proc=proc)
            yield proc, client
        finally:
            client.close()


def _wheel(client: ForceClient, wheel: str) -> dict[str, str]:
    diag = diagnostics_values(client.latest_diagnostics(after_ns=time.time_ns(), timeout=5.0))
    return diag[f"/tyre_node: wheel {wheel}"]


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def _largest_latency_s(client: ForceClient, wheel: str, sent: dict[tuple[str, int], int]) -> float:
    """The longest a state of `wheel` waited for its answer (send to receive, monotonic clock)."""
    return max((r.recv_ns - sent[(wheel, r.stamp_ns)] for r in client.snapshot()[(wheel, "fused")]),
               default=0) / 1e9


@pytest.mark.timeout(120)
def test_one_wheels_oversized_states_cost_the_other_wheels_nothing(node):
    proc, client = node
    client.clear()
    before = {k: int(v) for k, v in _wheel(client, "fl").items() if k.startswith("dropped.")}
    flooder = subprocess.Popen([sys.executable, "-c", FLOOD], stdout=subprocess.PIPE, text=True)
    assert flooder.stdout.readline().strip() == "ready"
    others = WHEELS[1:]
    sent: dict[tuple[str, int], int] = {}

    def tick(i: int) -> None:
        for w in others:
            stamp = 10**12 + i * 5_000_000
            sent[(w, stamp)] = time.monotonic_ns()  # the clock of Received.recv_ns
            client.publish_state(w, GOOD, stamp_ns=stamp)
    ticks = run_paced(tick, 3.0, 200.0)
    assert flooder.wait(timeout=60) == 0
    client.wait_until(lambda: all(client.count(w, "fused") >= ticks for w in others), 30, proc,
                      "every state of the other wheels answered")
    waits = {w: _largest_latency_s(client, w, sent) for w in others}
    fl = _wheel(client, "fl")
    oversized = int(fl["dropped.oversized_state"]) - before.get("dropped.oversized_state", 0)
    too_many = int(fl["dropped.too_many_channels"]) - before.get("dropped.too_many_channels", 0)
    print(f"{ticks} ticks on {others}: all answered; longest wait for an answer {waits}; fl: {oversized} "
          f"oversized, {too_many} with too many channels")
    assert oversized == 10 and too_many == 290, fl
    assert all(client.count(w, "fused") == ticks for w in others)
    # The wait of each state for its answer, not the gap between answers: a gap also grows when this
    # test process (publisher and reader in one) is descheduled, which a loaded 2-core machine does
    # for 0.5 s at times. Before the fix, the other wheels' states waited behind the decoding of fl's
    # 1e6 names, 1.1 s in all; screened unread now, they wait what the machine's load makes them.
    assert max(waits.values()) < 0.8, waits


@pytest.mark.timeout(120)
def test_ever_new_unknown_names_grow_neither_memory_nor_log(node):
    proc, client = node
    client.clear()
    rss0 = _rss_kib(proc.pid)
    lines0 = proc.log_text().count("unknown state channel")
    n, per_state = 1500, 60  # 90 000 names never seen before, within bad_input.max_channels
    for i in range(n):
        names = REQUIRED + [f"u{i}_{k}_{'y' * 40}" for k in range(per_state)]
        client.publish_state("fl", names=names, positions=[0.03, 0.02, 4000.0] + [0.0] * per_state,
                             stamp_ns=2 * 10**12 + i * 10**6)
        if i % 50 == 49:  # at most ~50 in flight: the node's qos.depth is 100
            client.wait_until(lambda i=i: client.count("fl", "fused") >= i - 49, 30, proc, "answers")
    client.wait_until(lambda: client.count("fl", "fused") >= n, 60, proc, "every state answered")
    time.sleep(0.3)
    rss = _rss_kib(proc.pid) - rss0
    lines = proc.log_text().count("unknown state channel") - lines0
    fl = _wheel(client, "fl")
    print(f"{n} states x {per_state} new unknown names: RSS {rss:+d} KiB, {lines} warning lines; "
          f"unknown_channel_states {fl['unknown_channel_states']}")
    assert lines <= 4, lines          # throttled: one line per diagnostics.log_throttle (5 s)
    assert rss < 8 * 1024, rss        # main: every name remembered (+ log lines of 60 names each)
    assert int(fl["unknown_channel_states"]) >= n


@pytest.mark.timeout(60)
def test_an_absurd_reference_is_refused_and_counted(node):
    proc, client = node
    before = int(_wheel(client, "fr")["references_absurd"])
    for i, value in enumerate((1e300, -1e7, 2000.0)):
        stamp = 3 * 10**12 + i * 10**9
        client.publish_state("fr", GOOD, stamp_ns=stamp)
        client.publish_reference("fr", stamp, (value, 0.0, 4000.0, 0.0, 0.0, 0.0))
    client.wait_until(lambda: int(_wheel(client, "fr")["reference_pairs"]) >= 1
                      and int(_wheel(client, "fr")["references_absurd"]) >= before + 2, 10, proc, "the pair")
    fr = _wheel(client, "fr")
    assert int(fr["references_absurd"]) == before + 2, fr
    assert math.isfinite(float(fr["rmse.fused.Fx"])), fr


@pytest.mark.timeout(60)
def test_a_gap_in_the_stamp_sequence_shows_in_diagnostics(node):
    proc, client = node
    client.clear()
    stamps = [4 * 10**12 + i * 1_000_000 for i in range(200) if not 100 <= i < 120]  # 20 states never sent
    client.publish_state("rr", GOOD, stamp_ns=stamps[0])  # after the earlier tests' stamps: a pause
    client.wait_until(lambda: client.count("rr", "fused") == 1, 20, proc, "the first answer")
    before = _wheel(client, "rr")
    for i, s in enumerate(stamps[1:]):
        client.publish_state("rr", GOOD, stamp_ns=s)
        if i % 20 == 19:
            time.sleep(0.01)
    client.wait_until(lambda: client.count("rr", "fused") >= len(stamps), 20, proc, "answers")
    rr = _wheel(client, "rr")
    assert int(rr["stamp_gaps"]) - int(before["stamp_gaps"]) == 1, rr
    missing = int(rr["stamp_gaps.missing_estimate"]) - int(before["stamp_gaps.missing_estimate"])
    assert missing == 20, rr


def test_log_throttle_bounds_lines_per_wheel_and_in_total():
    from tyre_node.ros.diagnostics import LogThrottle

    throttle = LogThrottle(total=20)
    admitted = [(str(w), r) for t in range(100) for w in range(50) for r in ("a", "b")
                if throttle.admit((str(w), r), t * 0.01, 5.0) is not None]
    assert len(admitted) == 20  # 100 wheel/reason keys flooding for 1 s: one period, 20 lines in all
    assert len(set(admitted)) == 20  # and each key at most once per period
    assert throttle.admit(admitted[0], 5.0, 5.0) == 99  # its next line says how many were left out


def test_stamp_gaps_estimate_the_states_missing():
    from tyre_node.ros.diagnostics import StampGaps

    gaps = StampGaps()
    for dt in [1_000_000] * 50 + [6_000_000] + [1_000_000] * 50 + [2 * 10**9] + [4_000_000] * 10 + [12_000_000]:
        gaps.add(dt)
    assert (gaps.count, gaps.missing, gaps.largest_ns) == (3, 5 + 2, 2 * 10**9)


@pytest.mark.timeout(120)
def test_model_switches_under_load_lose_nothing_and_keep_the_latency(node):
    """Issue 14 defect 2: a .tir that hung (a FIFO behind the path) or stalled (a large file) every
    wheel while the serving thread read and built it. Now the build runs off the serving thread: 4
    wheels x 100 Hz keep being answered, all of them, while the node switches between two tyres,
    loads a tyre file just below the size cap and refuses a FIFO, a /dev/zero link and a folder."""
    proc, client = node
    models = MODELS_DIR[0]
    share = package_share() / "config" / "tyres"
    book, mf61 = share / "PacejkaBook_Defaults.tir", share / "MagicFormula61_Paramerters.tir"
    big = models / "big.tir"  # the default tyre plus 0.45 MB of parameters nobody reads, just below the cap
    big.write_text(book.read_text() + "[PADDING]\n" + "".join(f"PAD{k} = {k}.5\n" for k in range(26_000)))
    assert 4e5 < big.stat().st_size < 512 * 1024
    os.mkfifo(models / "fifo.tir")
    (models / "zero.tir").symlink_to("/dev/zero")
    (models / "folder.tir").mkdir()
    client.clear()
    sent: dict[tuple[str, int], int] = {}

    def tick(i: int) -> None:
        for w in WHEELS:
            stamp = 5 * 10**12 + i * 5_000_000
            sent[(w, stamp)] = time.monotonic_ns()  # the clock of Received.recv_ns
            client.publish_state(w, GOOD, stamp_ns=stamp)

    switching = {"start": None, "end": None, "refusals": [], "accepted": 0}

    def switcher() -> None:
        time.sleep(2.0)  # 2 s of plain serving first: the usual latency
        switching["start"] = time.monotonic_ns()
        for value in (mf61, big, models / "fifo.tir", book, models / "zero.tir", mf61, models / "folder.tir", book):
            t = time.monotonic()
            [r] = client.set_parameters({"pacejka.tir_file": str(value)})
            if r.successful:
                switching["accepted"] += 1
            else:
                switching["refusals"].append((value.name, r.reason, time.monotonic() - t))
        switching["end"] = time.monotonic_ns()

    thread = threading.Thread(target=switcher)
    thread.start()
    ticks = run_paced(tick, 6.0, 100.0)  # 4 x 100 Hz: this test process keeps up (it reads 3 outputs per state)
    thread.join(timeout=60)
    client.wait_until(lambda: all(client.count(w, "fused") >= ticks for w in WHEELS), 30, proc, "every answer")
    got = client.snapshot()
    latency = {"before": [], "during": []}
    for w in WHEELS:
        assert sorted(r.stamp_ns for r in got[(w, "fused")]) == sorted(s for (ww, s) in sent if ww == w), w
        for r in got[(w, "fused")]:
            sent_ns = sent[(w, r.stamp_ns)]
            phase = "during" if switching["start"] <= sent_ns <= switching["end"] else "before" \
                if sent_ns < switching["start"] else None
            if phase:
                latency[phase].append((r.recv_ns - sent_ns) / 1e6)
    p99 = {k: float(np.percentile(v, 99)) for k, v in latency.items()}
    print(f"{ticks} ticks x 4 wheels, all answered; {switching['accepted']} switches, refused "
          f"{[(n, round(s, 2)) for n, _, s in switching['refusals']]}; p99 latency before {p99['before']:.1f} ms, "
          f"during the switching {p99['during']:.1f} ms ({len(latency['during'])} states)")
    assert switching["accepted"] == 5 and len(switching["refusals"]) == 3, switching
    assert all(s < 2.0 for _, _, s in switching["refusals"]), switching["refusals"]  # refused at once
    # a bound, not "the usual p99": on this shared 2-core machine the switching (two builds, one of a file
    # near the cap) raised it from 7-22 ms to 32-48 ms in the runs of 2026-12-17 (main: a FIFO hangs the node)
    assert p99["during"] <= max(3 * p99["before"] + 10.0, 100.0), p99

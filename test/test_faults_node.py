"""Node faults, against a real node process over loopback DDS.

- kill -9 of the node while it records 4 wheels: the reader recovers >= 99.9 % of the state
  messages the node had taken more than one flush period before the kill (taken as: answered on
  force/fused before t_kill - flush_period - 50 ms, the 50 ms covering delivery on a busy machine),
  and `tyre bag repair` makes the folder whole (every file closed cleanly, metadata.yaml).
  Rate: `make test` runs 4 x 250 Hz. On this shared 2-core machine the recording node does not
  keep up with 4 x 1 kHz (measured: it had taken 5350 of 14732 states published 3.7 s into a 1 kHz
  run, so its publisher-side history of 1000 overflowed and DDS dropped states in the middle --
  which made the old "first N states" bookkeeping report a recorder loss that was not one); at
  4 x 250 Hz it keeps up. `make faults-full` runs the same test at the issue's 4 x 1 kHz
  (TYRE_FAULTS_RATE_HZ=1000); the 99.9 % criterion is the same at both rates.
- disk full on a real 2 MiB tmpfs: forces keep flowing, the recorder reports state "error" at level
  ERROR in /diagnostics; when space returns the recording resumes by itself in a new file of the
  same bag, counting what was lost meanwhile.
- a publisher process killed mid-stream, stamps jumping backwards, a wheel going silent: the other
  wheels are served without a single loss and the diagnostics say which wheels have no input.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from testing.harness import ForceClient, NodeProcess

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))
WHEELS = ("fl", "fr", "rl", "rr")
STATE = {"slip_ratio": 0.03, "slip_angle": 0.02, "vertical_load": 4000.0}
T0 = 1_700_000_000_000_000_000
FLUSH_S = 0.25
# The scenario and disk-full tests subscribe to every output (3 per state): 250 Hz per wheel keeps this
# test process from being the bottleneck on a shared 2-core machine.
RATE = 250.0
# kill -9 rate: `make test` runs 4 x 250 Hz, a rate the recording node sustains on this shared 2-core
# machine; `make faults-full` sets TYRE_FAULTS_RATE_HZ=1000 for the 4 x 1 kHz (see module docstring).
KILL_RATE_HZ = float(os.environ.get("TYRE_FAULTS_RATE_HZ", "250"))
LEVEL_NAMES = {DiagnosticStatus.OK: "OK", DiagnosticStatus.WARN: "WARN", DiagnosticStatus.ERROR: "ERROR",
               DiagnosticStatus.STALE: "STALE"}


def publish_paced(client: ForceClient, wheels, seconds: float, rate_hz: float = 1000.0, start_index: int = 0,
                  stamp_of=lambda wheel, i: T0 + i * 1_000_000, stop=None) -> tuple[int, list[int]]:
    """Publish one state per wheel per tick at `rate_hz` (catching up in bursts when late).
    Returns (ticks published, wall-clock ns of each tick)."""
    from testing.harness import run_paced
    walls: list[int] = []

    def tick(i: int) -> None:
        walls.append(time.time_ns())
        for w in wheels:
            client.publish_state(w, STATE, stamp_ns=stamp_of(w, start_index + i))
    return run_paced(tick, seconds, rate_hz, stop), walls


def wait_for(predicate, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def ros_now_ns() -> int:
    return time.time_ns()  # the node's ROS clock is the system clock


def record_args(directory: Path, *extra: str) -> list[str]:
    return ["-p", "record.enabled:=true", "-p", f"record.dir:={directory}", "-p", f"record.flush_period:={FLUSH_S}",
            "-p", "qos.depth:=1000", "-p", "diagnostics.period:=0.25", *extra]


# ------------------------------------------------------------------------------------ kill -9
def _inputs_per_wheel(msg) -> dict[str, int]:
    return {s.name.rsplit("wheel ", 1)[1]: int({kv.key: kv.value for kv in s.values}["inputs"])
            for s in msg.status if ": wheel " in s.name}


def test_kill_9_while_recording_loses_at_most_the_last_flush_period(tmp_path):
    """Runs at KILL_RATE_HZ per wheel (module docstring: 250 Hz in `make test`, 1 kHz in `make
    faults-full`). What the node had taken is known exactly from its own outputs: it records a state
    before it evaluates it, so every state whose force/fused output reached us more than one flush
    period (+ 50 ms for the output's own delivery) before the kill was in the recorder by then.
    >= 99.9 % of those must be in the bag. The node's /diagnostics input counts are printed too:
    with reliable in-order delivery and no loss in DDS they give the same set."""
    from tyre_node.bag.reader import BagReader

    from testing.harness import LoadDriver

    bags = tmp_path / "bags"
    with NodeProcess(record_args(bags)) as proc:
        driver = LoadDriver(WHEELS, outputs=True, keep_answers=True)
        try:
            driver.wait_ready(alive=proc.alive)
            stamps = driver.run_paced(4.0, KILL_RATE_HZ)
            t_kill = time.time_ns()
            proc.kill()  # SIGKILL to the node's process group (its recorder's writer process included)
            with driver.lock:
                reports = list(driver.diagnostics)
                answers = {w: list(a) for w, a in driver.answers.items()}
        finally:
            driver.close()
        assert proc.proc.returncode == -signal.SIGKILL
    cutoff = t_kill - int((FLUSH_S + 0.05) * 1e9)
    taken = {w: {stamp for stamp, received in answers[w] if received < cutoff} for w in WHEELS}
    expected = sum(len(v) for v in taken.values())
    old = [m for m in reports if m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec < cutoff]
    counted = sum(_inputs_per_wheel(old[-1]).values()) if old else 0
    folders = [p for p in bags.iterdir() if p.is_dir()]
    assert len(folders) == 1, folders
    folder = folders[0]
    reader = BagReader(folder)
    assert not reader.closed_cleanly
    found = {w: set() for w in WHEELS}
    for m in reader.messages(topics=[f"/wheels/{w}/state" for w in WHEELS]):
        st = m.msg.header.stamp
        found[m.topic.split("/")[2]].add(st.sec * 1_000_000_000 + st.nanosec)
    recovered = sum(len(found[w] & taken[w]) for w in WHEELS)
    published = sum(1 for stamp in stamps if stamp < cutoff) * len(WHEELS)
    print(f"kill -9 at {len(WHEELS)} x {KILL_RATE_HZ:.0f} Hz: {len(stamps)} ticks published in 4 s; {expected} states "
          f"answered a flush period before the kill ({counted} counted by the node's diagnostics then, "
          f"{published} published by then), {recovered / max(expected, 1):.4%} of them in the bag; "
          f"{reader.message_count} messages on disk")
    assert expected > 1000, (expected, published)  # enough states to judge 99.9 %; keeping up is the soak's
    assert recovered >= 0.999 * expected, (recovered, expected)
    before = reader.message_count
    out = subprocess.run([sys.executable, "-m", "tyre_node", "bag", "repair", str(folder)], capture_output=True,
                         text=True, timeout=60, cwd=REPO)
    assert out.returncode == 0, out.stdout + out.stderr
    repaired = BagReader(folder)
    assert repaired.closed_cleanly, [r.error for r in repaired.reports]
    assert (folder / "metadata.yaml").is_file()
    assert repaired.message_count >= before
    assert sum(1 for _ in repaired.messages(topics=["/wheels/fl/state"], decode=False)) >= len(found["fl"])


# ------------------------------------------------------------------------------------ disk full
# small_tmpfs: the real 2 MiB file system fixture lives in conftest.py


def _node_values(client: ForceClient) -> list[tuple[DiagnosticStatus, dict]]:
    """(status, values) of the node entry in the last few /diagnostics reports, newest last."""
    with client.lock:
        msgs = list(client.diagnostics[-3:])
    return [(s, {kv.key: kv.value for kv in s.values}) for m in msgs for s in m.status if s.name.endswith(": node")]


def test_disk_full_keeps_forces_flowing_reports_the_error_and_resumes(small_tmpfs):
    """A 2 MiB tmpfs with ~0.5 MiB free: the recording fills it. The recorder must report state
    "error" at level ERROR, every force must still be served, and when space returns the writer
    (which retries every flush period) must resume in a new file of the same bag, counting the
    messages lost meanwhile as recorder drops. An operator restart (record.enabled false -> true)
    still starts a new bag folder."""
    from tyre_node.bag.reader import BagReader

    filler = small_tmpfs / "filler.bin"
    filler.write_bytes(b"\0" * (1536 * 1024))
    bags = small_tmpfs / "bags"
    with NodeProcess(record_args(bags, "-p", "record.compression:=none")) as proc:
        client = ForceClient(WHEELS, depth=1000)
        try:
            client.wait_for_node(proc=proc)
            errored = {}

            def recorder_failed() -> bool:
                for status, values in _node_values(client):
                    if values.get("recorder.state") == "error":
                        errored.update(status=status, values=values)
                        return True
                return False

            publish_paced(client, WHEELS, seconds=20.0, rate_hz=RATE, stop=recorder_failed)
            assert errored, "the recorder never reported an error on a full disk"
            status, values = errored["status"], errored["values"]
            assert "No space left" in values["recorder.error"], values
            assert status.level == DiagnosticStatus.ERROR, (LEVEL_NAMES[status.level], status.message)
            # forces keep flowing: every state after the failure is answered on every wheel
            client.clear()
            n, _ = publish_paced(client, WHEELS, seconds=1.0, rate_hz=RATE, start_index=100_000)
            client.wait_until(lambda: all(client.count(w, "fused") >= n for w in WHEELS), 10.0, proc,
                              "outputs after the disk filled up")
            assert proc.alive()
            # space returns: the writer resumes by itself within a few flush periods
            folder = next(p for p in bags.iterdir() if p.is_dir())
            files_before = sorted(p.name for p in folder.glob("*.mcap"))
            filler.unlink()
            t_free = time.monotonic()
            resumed = {}

            def recorder_resumed() -> bool:
                for _, values in _node_values(client):
                    if values.get("recorder.state") == "recording":
                        resumed.update(values)
                        return True
                return False

            publish_paced(client, WHEELS, seconds=10.0, rate_hz=RATE, start_index=200_000, stop=recorder_resumed)
            resume_s = time.monotonic() - t_free
            assert resumed, f"recording did not resume within 10 s of space returning: {_node_values(client)[-1:]}"
            assert int(resumed["recorder.dropped"]) > 0, resumed  # what was lost meanwhile is counted
            publish_paced(client, WHEELS, seconds=1.0, rate_hz=RATE, start_index=250_000)
            after = [v for _, v in _node_values(client)][-1]
            assert after["recorder.state"] == "recording" and int(after["recorder.messages"]) > \
                int(resumed["recorder.messages"]), (resumed, after)
            files_after = sorted(p.name for p in folder.glob("*.mcap"))
            new_files = sorted(set(files_after) - set(files_before))
            assert new_files, (files_before, files_after)
            # the file the full disk cut short is made whole once recording resumes: no manual
            # `tyre bag repair` (issue 14 defect 7); the repair runs in the writer process
            cut_whole = wait_for(lambda: all(BagReader(folder / f).closed_cleanly for f in files_before), 5.0)
            assert cut_whole, [(f, BagReader(folder / f).reports[0].error) for f in files_before]
            print(f"disk full: error reported at level ERROR ({values['recorder.error']!r}); resumed "
                  f"{resume_s:.2f} s after space returned (flush period {FLUSH_S} s) in {new_files}, "
                  f"{resumed['recorder.dropped']} messages counted as lost")
            # an operator restart of the recording through the parameters starts a new bag
            assert client.set_parameters({"record.enabled": False})[0].successful
            assert client.set_parameters({"record.enabled": True})[0].successful
            restarted = {}

            def writing_again() -> bool:  # the new writer process needs a moment to start on a busy machine
                for _, values in _node_values(client):
                    if values.get("recorder.state") == "recording" and int(values["recorder.messages"]) > 0:
                        restarted.update(values)
                        return True
                return False

            publish_paced(client, WHEELS, seconds=10.0, rate_hz=RATE, start_index=300_000, stop=writing_again)
            assert restarted, _node_values(client)[-1:]
            assert len([p for p in bags.iterdir() if p.is_dir()]) == 2
        finally:
            client.close()
    # the whole bag reads with rosbags, which refuses a bag with a cut file
    from rosbags.rosbag2 import Reader
    with Reader(folder) as whole:
        assert sum(1 for _ in whole.messages()) == BagReader(folder).message_count > 0
    # the resumed file holds the states published after the resume, and reads back
    resumed_file = BagReader(folder / new_files[-1])
    stamps = [m.msg.header.stamp for m in resumed_file.messages(topics=["/wheels/fl/state"])]
    late = [st.sec * 1_000_000_000 + st.nanosec for st in stamps]
    assert any(T0 + 250_000 * 1_000_000 <= x for x in late), len(late)


# ------------------------------------------------------------------------------------ fuzz (short)
@pytest.fixture(scope="module")
def fuzz_run():
    """The `make fuzz` run (tools/fuzz_node.py) with 3000 messages, 20 % of them raw CDR bytes; seed 1
    draws two 0-byte payloads (sent as one NUL byte: see the tool's docstring)."""
    from fuzz_node import fuzz, report

    result = fuzz(3000, seed=1, progress=False)
    print(report(result))
    return result


def test_fuzz_short_named_records_and_raw_cdr(fuzz_run):
    """Exact: every message sent is counted by the node, each drop under the predicted reason (raw
    payloads predicted zero-padded to 4 bytes, as DDS delivers them), one output per model per
    accepted state."""
    from fuzz_node import report

    result = fuzz_run
    assert result.raw_sent > 400 and result.malformed_cdr > 100
    assert result.predicted["accepted"] > 800 and len(result.predicted) >= 9
    assert result.empty_replaced >= 1  # the stall-causing draw exists in this stream
    assert not result.failures, report(result)
    # runs before the module-scoped scenario node below exists: one tyre_node on the domain


@pytest.mark.xfail(strict=True, reason="rmw_fastrtps_cpp (Jazzy): a 0-byte payload stalls the publisher's reliable "
                   "stream for good -- it and every later sample never reach the subscriber (below the node; see "
                   "tools/fuzz_node.py docstring)")
def test_a_zero_byte_payload_does_not_stall_the_stream(fuzz_run):
    sent, counted = fuzz_run.empty_probe
    assert counted == sent + 1, f"{counted} inputs counted for 1 empty payload + {sent} valid states"


# ------------------------------------------------------------------- vanishing, backwards, silent
CHILD_PUBLISHER = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, %r)  # the test tooling (tools/testing/)
    from testing.harness import ForceClient
    client = ForceClient(["fl"], depth=1000)
    client.wait_until(lambda: client.state_pubs["fl"].get_subscription_count() > 0, 20.0)
    print("ready", flush=True)
    i = 0
    t0 = time.monotonic()
    while True:
        i += 1
        client.publish_state("fl", {"slip_ratio": 0.03, "slip_angle": 0.02, "vertical_load": 4000.0},
                             stamp_ns=%d + i * 1_000_000)
        time.sleep(max(0.0, t0 + i / %d - time.monotonic()))
""" % (str(REPO / "tools"), T0, RATE))


@pytest.fixture(scope="module")
def scenario():
    """Phase 1 (1.5 s): a child process publishes fl, this process fr, rl, rr, all at RATE (250 Hz).
    Phase 2 (3 s): the child is killed (-9), rl goes silent, fr's stamps jump back 0.5 s."""
    with NodeProcess(["-p", "qos.depth:=1000", "-p", "diagnostics.period:=0.25"]) as proc:
        client = ForceClient(WHEELS, depth=1000)
        child = subprocess.Popen([sys.executable, "-c", CHILD_PUBLISHER], stdout=subprocess.PIPE, text=True,
                                 env=os.environ.copy(), start_new_session=True)
        try:
            client.wait_for_node(proc=proc)
            assert child.stdout.readline().strip() == "ready"
            n1, _ = publish_paced(client, ("fr", "rl", "rr"), seconds=1.5, rate_hz=RATE)
            client.wait_until(lambda: client.count("fl", "fused") > 0, 10.0, proc, "fl outputs")
            fl_before = client.count("fl", "fused")
            os.killpg(child.pid, signal.SIGKILL)
            child.wait(timeout=5)
            t_phase2 = ros_now_ns()
            def jump(w: str, i: int) -> int:  # fr's stamps jump 0.5 s back
                return T0 + i * 1_000_000 - (500_000_000 if w == "fr" else 0)

            # 3 s: on a busy machine the node may still be working off fl's backlog a second after the kill
            n2, _ = publish_paced(client, ("fr", "rr"), seconds=3.0, rate_hz=RATE, start_index=n1, stamp_of=jump)
            t_end = ros_now_ns()
            client.wait_until(lambda: client.count("rr", "fused") >= n1 + n2, 20.0, proc, "rr outputs")
            client.wait_until(lambda: client.count("fr", "fused") >= n1 + n2, 20.0, proc, "fr outputs")
            # the last report made while fr and rr were still publishing, a second into phase 2
            with client.lock:
                during = [m for m in client.diagnostics
                          if t_phase2 + 1e9 < m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec < t_end]
            assert during, "no /diagnostics report during phase 2"
            statuses = {st.name.rsplit("wheel ", 1)[1]: st for st in during[-1].status if ": wheel " in st.name}
            yield {"proc": proc, "client": client, "n1": n1, "n2": n2, "fl_before": fl_before,
                   "t_phase2": t_phase2, "statuses": statuses, "snapshot": client.snapshot()}
        finally:
            if child.poll() is None:
                os.killpg(child.pid, signal.SIGKILL)
                child.wait(timeout=5)
            client.close()


def test_other_wheels_are_served_without_loss(scenario):
    s, snap = scenario, scenario["snapshot"]
    assert s["proc"].alive()
    assert s["fl_before"] > 0  # the child's wheel was served while it lived
    for w in ("fr", "rr"):
        for m in ("pacejka", "brush", "fused"):
            assert len(snap[(w, m)]) == s["n1"] + s["n2"], (w, m, len(snap[(w, m)]))
    assert len(snap[("rl", "fused")]) == s["n1"]


def test_backward_stamps_are_served_with_their_own_stamps(scenario):
    s, snap = scenario, scenario["snapshot"]
    stamps = [r.stamp_ns for r in snap[("fr", "fused")]]
    expected = [T0 + i * 1_000_000 for i in range(s["n1"])] + \
               [T0 + i * 1_000_000 - 500_000_000 for i in range(s["n1"], s["n1"] + s["n2"])]
    assert stamps == expected
    import math
    assert all(math.isfinite(x) for r in snap[("fr", "fused")] for x in r.values)


def test_diagnostics_name_the_wheels_without_input(scenario):
    statuses = scenario["statuses"]
    for w in ("fl", "rl"):
        assert statuses[w].level == DiagnosticStatus.STALE and "no input" in statuses[w].message, statuses[w]
    for w in ("fr", "rr"):
        assert statuses[w].level == DiagnosticStatus.OK, statuses[w]
        values = {kv.key: kv.value for kv in statuses[w].values}
        assert float(values["input_rate_hz"]) > 0.0 and int(values["dropped"]) == 0, values


def test_diagnostics_count_backward_stamps(scenario):
    values = {kv.key: kv.value for kv in scenario["statuses"]["fr"].values}
    keys = [k for k in values if "backward" in k or "stamp" in k or "restart" in k]
    assert keys and int(values[keys[0]]) >= 1, sorted(values)


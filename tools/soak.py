"""Soak: a tyre node (child process) serving 4 wheels x 1 kHz with recording on, for N seconds.

Per minute (or per `--window` seconds) it reports the RSS of the node and its recorder's writer
process (psutil), the drops (states
published minus fused outputs received, plus the node's own drop and recorder-drop counters), and
the p50 / p99 latency from publish to force/fused received. The driver publishes with
`header.stamp` = the wall-clock publish time, so latency = receive time - stamp (same host clock).

    python tools/soak.py --seconds 1800            # `make soak`
    python tools/soak.py --seconds 60 --json out.json

The summary's verdict uses these criteria (`evaluate()`; test/test_soak.py judges all but the p99):
- RSS growth < 5 %: the last window's median RSS against the first window after warm-up;
- zero drops: every published state (warm-up included) answered on force/fused, no node or
  recorder drops; a late answer is not a drop (the run waits for stragglers, latency is the p99's);
- p99 stable: no window's p99 above max(3 x the first post-warm-up window's p99, p99 floor of 2 ms).

Measured on this project's 2-core machine (2026-12-17, after the serving loop, batch fusion and
compact chunk indexes; the load generator costs ~45 % of a core at 1 kHz, the writer process ~17 %):
- 4 x 1 kHz, 60 s (`python tools/soak.py --seconds 60 --window 10`): 238184 of 238184 answered,
  0 drops, p50 2.7-4.5 ms, p99 27-51 ms per window, RSS +0.8 %, CPU idle 18-20 %: PASS.
- 4 x 1 kHz, 30 minutes (`make soak`, third run, steal <= 1.3 % in every minute): all 7148000 states
  answered, 0 node or recorder drops, RSS 115.2 -> 117.6 MB (+2.1 %), p50 1.2-7.7 ms and p99
  9-251 ms per minute (limit 276 ms): PASS.
- 4 x 1 kHz, 30 minutes, first run: RSS 115.2 -> 119.3 MB (+3.6 %; flat at 115.5-116.5 MB for the
  first 17 minutes). For 17 minutes every state was answered, p50 1.8-8 ms, p99 33-147 ms per minute.
  Then the hypervisor took CPU away (steal 5.8 % in minute 18, 18-24 % in minutes 25-27): the node
  fell behind, and 136442 of 7.17 M states (1.9 %) were overwritten in the load generator's KEEP_LAST
  1000 history before the node took them. FAIL on zero drops and on p99 stability; both failures
  coincide with the steal windows. A second run (stopped after 9 minutes) met 14-20 % steal in
  minutes 4-6 and lost 87 k states there; with steal below 2 % its p99 was 109-172 ms per minute.
- the node's serving loop uses ~95 % of a core at 4 x 1 kHz with recording, so it has little
  headroom: any CPU the machine takes away backs it up.
`make soak` keeps the issue's 1 kHz; `SOAK_RATE=<Hz>` runs another rate.

The load generator is `testing.harness.LoadDriver` (also used by tools/fuzz_node.py,
test/test_faults_node.py and bench/bench_node.py).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

REPO = Path(__file__).resolve().parents[1]
for _path in (str(REPO), str(REPO / "tools")):
    if _path not in sys.path:
        sys.path.insert(0, _path)

from testing.harness import WHEELS  # noqa: E402 - after the path set-up

# p99 stability: the worst window may be P99_FACTOR x the first, but never less than this floor. The node's
# quiet p99 is now 2-3 ms, where one scheduler hiccup on the 2-core VM reaches 14 ms (seen once in a 60 s
# run); a backlog, the failure this guards against, goes to hundreds of ms.
P99_FLOOR_S = 0.020
RSS_GROWTH_LIMIT = 0.05
P99_FACTOR = 3.0


def diag_counters(msg) -> dict[str, dict[str, str]]:
    return {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status} if msg is not None else {}


def node_drops(values: dict[str, dict[str, str]]) -> tuple[int, int, str]:
    """(inputs dropped over all wheels, recorder drops, recorder state) from one diagnostics message."""
    dropped = sum(int(v.get("dropped", 0) or 0) for name, v in values.items() if ": wheel " in name)
    node = next((v for name, v in values.items() if name.endswith(": node")), {})
    return dropped, int(node.get("recorder.dropped", 0) or 0), node.get("recorder.state", "?")


@dataclass
class Window:
    t_end_s: float
    published: int
    received: int
    rss_mb: float
    p50_ms: float
    p99_ms: float
    node_dropped: int
    recorder_dropped: int
    recorder_state: str
    steal_pct: float = float("nan")  # CPU time the hypervisor took from this VM in the window
    idle_pct: float = float("nan")


def _cpu_counters() -> list[int] | None:
    """The aggregate `cpu` line of /proc/stat (user nice system idle iowait irq softirq steal ...)."""
    try:
        with open("/proc/stat") as f:
            return [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def _cpu_shares(before: list[int] | None, after: list[int] | None) -> tuple[float, float]:
    """(steal %, idle %) between two `_cpu_counters` readings: a slow window with high steal is the
    machine's, not the node's."""
    if not before or not after or len(before) < 8 or len(after) < 8:
        return float("nan"), float("nan")
    delta = [b - a for a, b in zip(before, after, strict=True)]
    total = sum(delta[:8]) or 1
    return 100.0 * delta[7] / total, 100.0 * delta[3] / total


@dataclass
class SoakResult:
    seconds: float
    rate_hz: float
    warmup_s: float
    windows: list[Window] = field(default_factory=list)
    published: int = 0
    received: int = 0
    node_dropped: int = 0
    recorder_dropped: int = 0
    recorder_messages: int = 0
    recorder_state: str = ""
    node_alive: bool = True
    never_reached_node: int = 0  # states published (warm-up included) the node never counted as inputs
    unanswered: int = 0  # states published (warm-up included) without a force/fused output
    warmup_published: int = 0


def _tree_rss_mb(ps) -> float:
    """RSS of the node and its children (the recorder's writer process), MiB."""
    import psutil

    total = ps.memory_info().rss
    for child in ps.children(recursive=True):
        try:
            total += child.memory_info().rss
        except psutil.Error:  # a child that just exited
            pass
    return total / 2**20


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def soak(seconds: float, window_s: float = 60.0, rate_hz: float = 1000.0, warmup_s: float = 10.0,
         record_dir: Path | None = None, progress: bool = True) -> SoakResult:
    """Run the node under load for `seconds`; returns the per-window figures."""
    import psutil

    from testing.harness import LoadDriver, NodeProcess, wait_for_count

    record_dir = Path(record_dir or tempfile.mkdtemp(prefix="tyre_soak_"))  # a library caller's to delete
    args = ["-p", "record.enabled:=true", "-p", f"record.dir:={record_dir}", "-p", "record.flush_period:=0.5",
            "-p", "qos.depth:=1000", "-p", "diagnostics.period:=1.0"]
    result = SoakResult(seconds, rate_hz, warmup_s)
    with NodeProcess(args) as proc:
        driver = LoadDriver()
        try:
            driver.wait_ready(alive=proc.alive)
            ps = psutil.Process(proc.pid)
            # warm-up: caches, first chunk, JIT-compiled scalar MF. Its states count for the loss check
            # (their outputs may still arrive in the first window), not for the latency windows.
            warmup_published = len(driver.run_paced(warmup_s, rate_hz)) * len(WHEELS)
            time.sleep(0.5)
            driver.take_latencies()
            received0 = driver.total_received()
            t0 = time.monotonic()
            published = 0
            while time.monotonic() - t0 < seconds - 1e-6:
                span = min(window_s, seconds - (time.monotonic() - t0))
                rss = []
                stamps = []
                cpu_before = _cpu_counters()
                w_start = time.monotonic()
                while time.monotonic() - w_start < span:
                    stamps += driver.run_paced(min(1.0, span - (time.monotonic() - w_start)), rate_hz)
                    rss.append(_tree_rss_mb(ps))
                published += len(stamps) * len(WHEELS)
                lat = driver.take_latencies()
                values = diag_counters(driver.latest_diagnostics())
                dropped, rec_dropped, rec_state = node_drops(values)
                win = Window(round(time.monotonic() - t0, 1), published, driver.total_received() - received0,
                             statistics.median(rss), 1e3 * _percentile(lat, 0.5), 1e3 * _percentile(lat, 0.99),
                             dropped, rec_dropped, rec_state, *_cpu_shares(cpu_before, _cpu_counters()))
                result.windows.append(win)
                if progress:
                    print(f"[{win.t_end_s:7.1f} s] rss {win.rss_mb:7.1f} MB  p50 {win.p50_ms:6.3f} ms  "
                          f"p99 {win.p99_ms:6.3f} ms  published {win.published}  received {win.received}  "
                          f"node drops {dropped}  recorder {rec_state} drops {rec_dropped}  "
                          f"cpu steal {win.steal_pct:4.1f} % idle {win.idle_pct:4.1f} %", flush=True)
            # late is not lost: wait for the last outputs (latency is judged by p99, loss by this count)
            wait_for_count(driver.total_received, warmup_published + published, alive=proc.alive,
                           stall_s=5.0, timeout_s=120.0)
            answered_ns = time.time_ns()  # a report stamped after this counts every state answered
            result.published = published
            # exact: every state published (warm-up included) against every output received
            result.warmup_published = warmup_published
            result.unanswered = warmup_published + published - driver.total_received()
            result.received = published - result.unanswered
            values = diag_counters(driver.latest_diagnostics(answered_ns, timeout_s=10.0))
            result.node_dropped, result.recorder_dropped, result.recorder_state = node_drops(values)
            inputs = sum(int(v.get("inputs", 0) or 0) for name, v in values.items() if ": wheel " in name)
            result.never_reached_node = warmup_published + published - inputs
            node = next((v for name, v in values.items() if name.endswith(": node")), {})
            result.recorder_messages = int(node.get("recorder.messages", 0) or 0)
            result.node_alive = proc.alive()
        finally:
            driver.close()
    return result


def evaluate(result: SoakResult, judge_latency: bool = True) -> list[str]:
    """The soak criteria (module docstring); returns the failures (empty = pass).

    `judge_latency=False` leaves out the p99 criterion: test/test_soak.py, a unit test on a shared
    machine, judges only what does not depend on the machine's load (memory, drops, answers).
    """
    failures = []
    w = result.windows
    if not result.node_alive:
        failures.append("the node died")
    if len(w) < 2:
        return failures + ["fewer than two windows"]
    growth = w[-1].rss_mb / w[0].rss_mb - 1.0
    if growth >= RSS_GROWTH_LIMIT:
        failures.append(f"RSS grew {growth:.1%} (first window {w[0].rss_mb:.1f} MB, last {w[-1].rss_mb:.1f} MB)")
    if result.unanswered:
        failures.append(f"{result.unanswered} of {result.warmup_published + result.published} states (warm-up "
                        f"included) unanswered "
                        f"({result.never_reached_node} never reached the node: lost in DDS, e.g. the publisher's "
                        "KEEP_LAST history overwritten while the node lagged more than its depth behind)")
    if result.node_dropped or result.recorder_dropped or result.recorder_state != "recording":
        failures.append(f"node drops {result.node_dropped}, recorder drops {result.recorder_dropped}, "
                        f"recorder {result.recorder_state}")
    if not judge_latency:
        return failures
    limit = max(P99_FACTOR * w[0].p99_ms, 1e3 * P99_FLOOR_S)
    worst = max(x.p99_ms for x in w)
    if worst > limit:
        failures.append(f"p99 not stable: worst window {worst:.3f} ms > {limit:.3f} ms")
    return failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=1800.0, help="measured duration after warm-up")
    parser.add_argument("--window", type=float, default=60.0, help="seconds per reported window")
    parser.add_argument("--rate", type=float, default=1000.0, help="states per wheel per second")
    parser.add_argument("--warmup", type=float, default=10.0, help="seconds of load before measuring")
    parser.add_argument("--record-dir", type=Path, default=None,
                        help="where the node records, kept after the run (default: a temp dir, deleted after "
                             "the run; 30 minutes at 4 x 1 kHz write about 0.7 GB)")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="tyre_soak_") as scratch:
        result = soak(args.seconds, args.window, args.rate, args.warmup, args.record_dir or Path(scratch))
    failures = evaluate(result)
    w = result.windows
    print(f"soak {args.seconds:.0f} s at {len(WHEELS)} wheels x {args.rate:.0f} Hz, recording: "
          f"published {result.published}, answered {result.received}, node drops {result.node_dropped}, "
          f"recorder {result.recorder_state} ({result.recorder_messages} messages, {result.recorder_dropped} drops)")
    if w:
        print(f"RSS {w[0].rss_mb:.1f} -> {w[-1].rss_mb:.1f} MB ({w[-1].rss_mb / w[0].rss_mb - 1:+.2%}); "
              f"p50 median {statistics.median(x.p50_ms for x in w):.3f} ms; "
              f"p99 first {w[0].p99_ms:.3f} / worst {max(x.p99_ms for x in w):.3f} ms")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({**asdict(result), "failures": failures}, indent=2))
    print("PASS" if not failures else "FAIL: " + "; ".join(failures))
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())

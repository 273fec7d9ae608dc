"""Soak, CI length: 60 s with recording, the node in its own process, real DDS.

Rate: `make test` runs 4 wheels x 250 Hz (TYRE_SOAK_RATE_HZ, default 250). The issue's 4 x 1 kHz is
what `make soak` (30 min) and `make faults-full` (this test at TYRE_SOAK_RATE_HZ=1000) run. Why: on
this 2-core machine the node's serving loop uses ~95 % of a core at 4 x 1 kHz with recording, so a
CI machine that is loaded, or whose hypervisor steals CPU, would fail the 1 kHz run for reasons of
its own (figures in tools/soak.py). At 4 x 250 Hz there is headroom, so the criteria below, the
same at every rate, test the node rather than the machine.

Criteria (tools/soak.py `evaluate`, as `make soak` but without its latency criterion), measured
after a 10 s warm-up in 15 s windows:
- RSS growth < 5 %: the median RSS of the node plus its recorder's writer process in the last window
  against the first window;
- zero drops: every published state answered on force/fused, the node's drop counters and the
  recorder's drop counter all 0, the recorder still "recording".

The p99 publish -> force/fused latency per window is printed, not asserted: latency is a
performance figure, judged by the benchmarks (`make soak`, `python -m bench node`). A unit test on
a shared machine failed on it once (CI, 2026-12-18: one 15 s window at 22.9 ms, the others 2.6-2.9
ms, no drops, no RSS growth) for reasons of the machine's own.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
RATE_HZ = float(os.environ.get("TYRE_SOAK_RATE_HZ", "250"))


@pytest.mark.slow
def test_soak_60_s(tmp_path):
    from soak import WHEELS, evaluate, soak

    result = soak(60.0, window_s=15.0, rate_hz=RATE_HZ, warmup_s=10.0, record_dir=tmp_path / "bags", progress=True)
    w = result.windows
    print(f"soak 60 s at {len(WHEELS)} x {RATE_HZ:.0f} Hz: published {result.published}, answered {result.received}, "
          f"node drops {result.node_dropped}, recorder {result.recorder_state} {result.recorder_messages} msgs / "
          f"{result.recorder_dropped} drops; RSS {w[0].rss_mb:.1f} -> {w[-1].rss_mb:.1f} MB; p99 per window "
          f"{[round(x.p99_ms, 3) for x in w]} ms; p50 {[round(x.p50_ms, 3) for x in w]} ms")
    assert len(w) == 4 and result.published > 0.9 * 60.0 * RATE_HZ * len(WHEELS)
    failures = evaluate(result, judge_latency=False)
    assert not failures, failures

"""Bad input: the parser's reasons (in-process) and a hypothesis fuzz of >= 5000 messages against a
real node process over loopback DDS: the node stays alive, never publishes NaN, and the drop
counts in /diagnostics equal the counts this test expects from the documented rules."""
from __future__ import annotations

import math
import os
import time
from collections import Counter

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tyre_node.physics.state import (
    DROP_REASONS,
    KNOWN_CHANNELS,
    OPTIONAL_CHANNELS,
    REQUIRED_CHANNELS,
    ChannelDefaults,
    InputLimits,
    parse_state,
)

LIMITS = InputLimits()
DEFAULTS = ChannelDefaults()
NAN, INF = float("nan"), float("inf")
GOOD = {"slip_ratio": 0.05, "slip_angle": 0.02, "vertical_load": 4000.0}


# ---------------------------------------------------------------- the parser, in-process
@pytest.mark.parametrize("names, values, reason", [
    (["slip_ratio", "slip_angle", "vertical_load"], [0.1, 0.0], "length_mismatch"),
    (["slip_ratio", "slip_ratio", "slip_angle", "vertical_load"], [0.1, 0.1, 0.0, 1.0],
     "duplicate_channel"),
    (["slip_ratio", "vertical_load"], [0.1, 4000.0], "missing_channel"),
    (["slip_ratio", "slip_angle", "vertical_load"], [NAN, 0.0, 4000.0], "non_finite"),
    (["slip_ratio", "slip_angle", "vertical_load", "pressure"], [0.0, 0.0, 4000.0, INF],
     "non_finite"),
    (["slip_ratio", "slip_angle", "vertical_load"], [0.0, 0.0, -1.0], "negative_load"),
    (["slip_ratio", "slip_angle", "vertical_load"], [0.0, 0.0, 2e5], "absurd_load"),
    (["slip_ratio", "slip_angle", "vertical_load"], [11.0, 0.0, 4000.0], "absurd_slip"),
    (["slip_ratio", "slip_angle", "vertical_load"], [0.0, -1.6, 4000.0], "absurd_slip"),
    (["slip_ratio", "slip_angle", "vertical_load", "longitudinal_speed"], [0.0, 0.0, 1.0, 151.0],
     "absurd_speed"),
    (["slip_ratio", "slip_angle", "vertical_load", "angular_speed"], [0.0, 0.0, 1.0, -3000.0],
     "absurd_speed"),
    (["slip_ratio", "slip_angle", "vertical_load", "pressure"], [0.0, 0.0, 1.0, 0.0],
     "absurd_value"),
    (["slip_ratio", "slip_angle", "vertical_load", "road_friction"], [0.0, 0.0, 1.0, -0.1],
     "absurd_value"),
    (["slip_ratio", "slip_angle", "vertical_load", "road_friction"], [0.0, 0.0, 1.0, 0.0],
     "absurd_value"),
    # a positive but vanishing friction gave a NaN aligning moment: below min_road_friction
    (["slip_ratio", "slip_angle", "vertical_load", "road_friction"], [0.0, 0.05, 4000.0, 5e-324],
     "absurd_value"),
    (["slip_ratio", "slip_angle", "vertical_load", "road_friction"], [0.0, 0.05, 4000.0, 9.9e-4],
     "absurd_value"),
])
def test_parser_reasons(names, values, reason):
    result = parse_state(names, values, DEFAULTS, LIMITS)
    assert result.values is None and result.reason == reason, result
    assert reason in DROP_REASONS


def test_min_road_friction_is_finite_in_the_models():
    """At the lowest accepted friction every model output is finite (so no valid state becomes
    a non_finite_output drop)."""
    from tyre_node.physics import wheel
    from tyre_node.resources import default_tir_path
    model = wheel.WheelModel.from_tir(default_tir_path())
    for kappa, alpha in ((0.0, 0.05), (0.1, 0.0), (-0.3, -0.2)):
        inp = parse_state(["slip_ratio", "slip_angle", "vertical_load", "road_friction"],
                          [kappa, alpha, 4000.0, LIMITS.min_road_friction], DEFAULTS, LIMITS).values
        out = wheel.step(model, wheel.WheelState(), inp, 0)
        assert all(math.isfinite(x) for x in out.pacejka + out.brush), (kappa, alpha, out)


def test_parser_accepts_any_order_and_fills_defaults():
    names = ["vertical_load", "inclination_angle", "slip_angle", "slip_ratio", "tread_temp"]
    result = parse_state(names, [3000.0, 0.01, -0.05, 0.2, 80.0], DEFAULTS, LIMITS)
    v = result.values
    assert (v.Fz, v.kappa, v.alpha, v.gamma) == (3000.0, 0.2, -0.05, 0.01)
    assert (v.Vx, v.P, v.phit, v.road_friction, v.omega) == (
        DEFAULTS.longitudinal_speed, DEFAULTS.pressure, 0.0, 1.0, None)
    assert result.unknown == ("tread_temp",)
    assert parse_state(["slip_ratio", "slip_angle", "vertical_load"], [0.0, 0.0, 0.0],
                       DEFAULTS, LIMITS).values.Fz == 0.0  # a lifted wheel is a valid state


# ---------------------------------------------------------------- the oracle for the fuzz
def expected_reason(names: list[str], values: list[float]) -> str | None:
    """The documented rules (docs/DESIGN.md 'Bad input', params.py limits), first fault wins."""
    if len(names) != len(values):
        return "length_mismatch"
    if len(set(names)) != len(names):
        return "duplicate_channel"
    rec = dict(zip(names, values, strict=True))
    if any(ch not in rec for ch in REQUIRED_CHANNELS):
        return "missing_channel"
    if any(not math.isfinite(v) for k, v in rec.items() if k in KNOWN_CHANNELS):
        return "non_finite"
    Fz = rec["vertical_load"]
    if Fz < 0:
        return "negative_load"
    if Fz > 1.0e5:
        return "absurd_load"
    if abs(rec["slip_ratio"]) > 10.0 or abs(rec["slip_angle"]) > math.pi / 2:
        return "absurd_slip"
    if abs(rec.get("longitudinal_speed", 0.0)) > 150.0 or abs(rec.get("angular_speed", 0.0)) > 2000:
        return "absurd_speed"
    if abs(rec.get("inclination_angle", 0.0)) > math.pi / 4 \
            or not 0.0 < rec.get("pressure", 2.2e5) <= 2.0e6 \
            or abs(rec.get("turn_slip", 0.0)) > 10.0 \
            or not 1e-3 <= rec.get("road_friction", 1.0) <= 5.0:
        return "absurd_value"
    return None


PLAUSIBLE = {  # the operating range a vehicle can produce, edge cases included
    "slip_ratio": st.floats(-1.0, 1.0), "slip_angle": st.floats(-0.6, 0.6),
    "vertical_load": st.floats(0.0, 15000.0), "inclination_angle": st.floats(-0.15, 0.15),
    "longitudinal_speed": st.floats(0.0, 60.0), "pressure": st.floats(1.2e5, 4.0e5),
    "turn_slip": st.floats(-0.2, 0.2), "road_friction": st.floats(0.1, 1.5),
    "angular_speed": st.floats(0.0, 250.0),
}
WILD = st.one_of(st.sampled_from([NAN, INF, -INF, 1e300, -1e300, -1.0, 0.0, 1e6, -1e6]),
                 st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def state_messages(draw) -> tuple[list[str], list[float]]:
    names = [ch for ch in REQUIRED_CHANNELS if draw(st.integers(0, 19)) > 0]
    names += [ch for ch in OPTIONAL_CHANNELS if draw(st.booleans())]
    if draw(st.integers(0, 9)) == 0:
        names.append(draw(st.sampled_from(["tread_temp", "Slip_Ratio", "", "camber"])))
    if names and draw(st.integers(0, 19)) == 0:
        names.append(draw(st.sampled_from(names)))
    names = draw(st.permutations(names))
    values = [draw(WILD) if draw(st.integers(0, 9)) == 0 or n not in PLAUSIBLE
              else draw(PLAUSIBLE[n]) for n in names]
    cut = draw(st.integers(0, 29))
    if cut == 0 and values:
        values.pop()
    elif cut == 1:
        values.append(0.0)
    return list(names), values


# ---------------------------------------------------------------- the fuzz, over DDS
WHEELS = ("fl", "fr")
N_MESSAGES = 5000
BATCH = 10  # messages per hypothesis example


@pytest.fixture(scope="module")
def running_node():
    from testing.harness import ForceClient, NodeProcess
    with NodeProcess(["-p", "wheels:=[fl, fr]", "-p", "qos.depth:=10000",
                      "-p", "diagnostics.period:=0.25", "-p", "diagnostics.log_throttle:=1.0"]) as proc:
        client = ForceClient(WHEELS, depth=10000)
        try:
            client.wait_for_node(proc=proc)
            yield proc, client
        finally:
            client.close()


@pytest.mark.timeout(120)
def test_fuzz_bad_input(running_node):
    from testing.harness import diagnostics_values
    proc, client = running_node
    expected = {w: Counter() for w in WHEELS}
    valid = Counter()
    sent = [0]

    @settings(max_examples=N_MESSAGES // BATCH, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(batch=st.lists(st.tuples(state_messages(), st.sampled_from(WHEELS)),
                          min_size=BATCH, max_size=BATCH))
    def publish_batch(batch):
        for (names, values), wheel in batch:
            sent[0] += 1
            # stamps far apart: every state is evaluated on its own (no transient history)
            client.publish_state(wheel, names=names, positions=values, stamp_ns=sent[0] * 10**9)
            reason = expected_reason(names, values)
            if reason is None:
                valid[wheel] += 1
            else:
                expected[wheel][reason] += 1
        time.sleep(0.002)  # keep the reader's queue short on a shared 2-core machine

    publish_batch()
    assert sent[0] >= N_MESSAGES
    assert sum(sum(c.values()) for c in expected.values()) > 1000, "the fuzz must exercise drops"
    assert sum(valid.values()) > 1000, "the fuzz must exercise valid states too"

    client.wait_until(lambda: all(client.count(w, m) >= valid[w] for w in WHEELS
                                  for m in ("pacejka", "brush", "fused")), 60, proc, "outputs")
    t_done = time.time_ns()
    diag = diagnostics_values(client.latest_diagnostics(after_ns=t_done, timeout=5.0))
    assert proc.alive()
    for w in WHEELS:
        status = diag[f"/tyre_node: wheel {w}"]
        assert int(status["inputs"]) == valid[w] + sum(expected[w].values())
        assert int(status["outputs"]) == valid[w]
        got = {r: int(status[f"dropped.{r}"]) for r in DROP_REASONS}
        assert got == {r: expected[w].get(r, 0) for r in DROP_REASONS}, (w, got, expected[w])
        for m in ("pacejka", "brush", "fused"):
            received = client.snapshot()[(w, m)]
            assert len(received) == valid[w]
            assert all(all(math.isfinite(x) for x in r.values) for r in received)
    # still serving after the storm
    before = client.count("fl", "fused")
    client.publish_state("fl", GOOD, stamp_ns=(sent[0] + 1) * 10**9)
    client.wait_until(lambda: client.count("fl", "fused") == before + 1, 5, proc, "a last output")
